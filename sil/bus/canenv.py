"""vcan wherever Linux runs: run a command where a virtual CAN interface exists.

On a host whose kernel has CAN (``ip link add dev vcan0 type vcan`` works, or the interface is
already there) the command runs natively. Where the kernel has none (CONFIG_CAN off, as on our CI
machines) it runs inside user-mode Linux (Debian's ``user-mode-linux``: ``linux.uml``, a Linux 6.1
kernel as an ordinary process, with CAN, CAN_RAW, CAN_DEV and VCAN as modules). The guest's root file
system is this machine's own (hostfs), so the venv, the build and the project are the same files
inside, and whatever the command writes (outside /proc, /sys, /dev) is on the host when it ends.

Public API::

    host_has_can(iface="vcan0") -> bool
    run_with_vcan(argv, *, cwd=None, env=None, iface="vcan0", timeout_s=600.0, ...) -> CompletedRun

Settings (environment): ``GEAR_CANENV=auto|native|uml`` (default auto), ``GEAR_UML`` (path of the
UML kernel binary, default ``linux.uml`` on PATH), ``GEAR_UML_MEM`` (default 1024M),
``GEAR_UML_NICE`` (host nice value of the guest, default 0), ``GEAR_UML_XSTATE_SHIM=auto|0|1`` (see
sil/uml/xstate_preload.c: Debian's UML 6.1 cannot start a process on AVX-512/AMX hosts without it),
``GEAR_UML_CACHE`` (where the shim is built, default ~/.cache/gear-sil).

Inside the guest: one CPU, the job's environment exactly as given (plus GUEST_ENV_DEFAULTS where
unset), stdin /dev/null, /tmp is the host's /tmp, and clock_gettime is a real syscall (no vDSO),
as is every syscall a few microseconds: keep clock reads out of hot loops.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import platform
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

UML_DIR = Path(__file__).resolve().parent / "uml"
INIT_SCRIPT = UML_DIR / "uml_init.sh"
SHIM_SOURCE = UML_DIR / "xstate_preload.c"

# Exit statuses the init script uses for its own failures (the job never ran).
_INIT_MODULE_FAILED = 97
_INIT_IFACE_FAILED = 98

_IFACE_RE = re.compile(r"^[A-Za-z0-9_.-]{1,15}$")
_ENV_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

# Inside the guest, only state up to AVX is saved per thread (see xstate_preload.c): keep glibc's
# string functions off the AVX-512 registers and BLAS single-threaded (the guest has one CPU anyway).
GUEST_ENV_DEFAULTS: dict[str, str] = {
    "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD",
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


class CanEnvError(RuntimeError):
    """No CAN environment could be made (missing tool or module); the message says what to install."""


class CanEnvTimeout(CanEnvError):
    """The command did not finish in time; ``partial`` holds what it had written by then."""

    def __init__(self, message: str, partial: CompletedRun) -> None:
        super().__init__(message)
        self.partial = partial


@dataclasses.dataclass(frozen=True)
class CompletedRun:
    """The outcome of :func:`run_with_vcan`.

    ``boot_s`` is the user-mode Linux boot time (launch to "vcan up", 0 natively), ``wall_s`` the
    whole run, ``console`` the UML kernel console log (empty natively).
    """

    argv: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str
    used_uml: bool
    boot_s: float = 0.0
    wall_s: float = 0.0
    console: str = ""


def _can_socket_supported() -> bool:
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError):
        return False
    sock.close()
    return True


def _iface_is_up_can(iface: str) -> bool:
    base = Path("/sys/class/net") / iface
    try:
        if (base / "type").read_text().strip() != "280":  # ARPHRD_CAN
            return False
        return (base / "operstate").read_text().strip() in ("up", "unknown")
    except OSError:
        return False


def _quiet(cmd: list[str]) -> bool:
    try:
        return subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, timeout=20).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def host_has_can(iface: str = "vcan0", *, create: bool = True) -> bool:
    """True when this host's kernel has a CAN interface ``iface`` up (made with vcan if ``create``).

    Never raises: any failure (no AF_CAN, no permission, no vcan module) gives False.
    """
    _check_iface(iface)
    if _iface_is_up_can(iface):
        return True
    if not create:
        return False
    _quiet(["modprobe", "vcan"])
    if not _can_socket_supported():
        return False
    if not Path("/sys/class/net", iface).exists():
        _quiet(["ip", "link", "add", "dev", iface, "type", "vcan"])
    _quiet(["ip", "link", "set", iface, "up"])
    return _iface_is_up_can(iface)


def _check_iface(iface: str) -> None:
    if not _IFACE_RE.match(iface):
        raise ValueError(f"bad interface name {iface!r} (1 to 15 of [A-Za-z0-9_.-])")


def uml_binary() -> Path:
    """The UML kernel to boot: ``GEAR_UML`` or ``linux.uml`` on PATH; CanEnvError when there is none."""
    setting = os.environ.get("GEAR_UML", "linux.uml")
    found = (
        shutil.which(setting) if "/" not in setting else (setting if os.access(setting, os.X_OK) else None)
    )
    if not found:
        raise CanEnvError(
            f"no vcan: this kernel has no CAN support and the user-mode Linux kernel {setting!r} was not "
            "found (install Debian's packages user-mode-linux and kmod: apt-get install user-mode-linux kmod"
            "; or set GEAR_UML to the linux.uml binary)"
        )
    return Path(found)


def _uml_modules_dir(uml: Path) -> Path:
    """Where Debian keeps the modules of this UML kernel, checked before a boot is spent on it."""
    version = ""
    try:
        out = subprocess.run(
            [str(uml), "--version"], stdin=subprocess.DEVNULL, capture_output=True, timeout=20
        )
        version = out.stdout.decode(errors="replace").strip().split()[-1] if out.stdout.strip() else ""
    except (OSError, subprocess.TimeoutExpired, IndexError):
        version = ""
    base = Path("/usr/lib/uml/modules")
    candidates = [base / version] if version else sorted(base.glob("*"))
    for cand in candidates:
        if (cand / "kernel/drivers/net/can/vcan.ko").exists():
            return cand
    raise CanEnvError(
        f"no vcan: the CAN modules of user-mode Linux {version or '?'} are missing under {base} "
        "(reinstall Debian's user-mode-linux package)"
    )


def _needs_xstate_shim() -> bool:
    setting = os.environ.get("GEAR_UML_XSTATE_SHIM", "auto")
    if setting in ("0", "1"):
        return setting == "1"
    if platform.machine() != "x86_64":
        return False
    try:
        flags = next(
            line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")
        ).split()
    except (OSError, StopIteration):
        return True
    return any(f.startswith(("avx512", "amx")) for f in flags)


def _shim_cache_dir() -> Path:
    if "GEAR_UML_CACHE" in os.environ:
        return Path(os.environ["GEAR_UML_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "gear-sil"


def xstate_shim() -> Path:
    """Build (once, cached by source hash) and return the LD_PRELOAD shim for linux.uml."""
    source = SHIM_SOURCE.read_bytes()
    digest = hashlib.sha256(source).hexdigest()[:16]
    out = _shim_cache_dir() / f"uml_xstate_preload-{digest}.so"
    if out.exists():
        return out
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        raise CanEnvError(
            "user-mode Linux needs a small LD_PRELOAD shim on this CPU (AVX-512), and no C compiler was "
            "found to build it (install build-essential)"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")
    proc = subprocess.run(
        [cc, "-shared", "-fPIC", "-O2", "-std=gnu11", "-o", str(tmp), str(SHIM_SOURCE), "-ldl"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise CanEnvError(f"could not build {SHIM_SOURCE.name}: {proc.stderr.strip()}")
    os.replace(tmp, out)
    return out


def _check_program(program: str, cwd: Path, env: Mapping[str, str]) -> None:
    """A missing program is a clear error before any boot is spent on it."""
    if "/" in program:
        path = Path(program) if Path(program).is_absolute() else cwd / program
        if not path.is_file() or not os.access(path, os.X_OK):
            raise CanEnvError(f"cannot run {program}: no such executable (not built? run ./gear build)")
    elif shutil.which(program, path=env.get("PATH", os.defpath)) is None:
        raise CanEnvError(f"cannot run {program}: not found on PATH")


def _job_script(argv: Sequence[str], cwd: Path, env: Mapping[str, str], *, stderr_to_console: bool) -> str:
    """The shell script the guest runs (under ``env -i``: the environment is exactly ``env``)."""
    lines = ["# generated by sil/canenv.py: the job, run by uml_init.sh inside user-mode Linux"]
    for name, value in env.items():
        if _ENV_NAME_RE.match(name):
            lines.append(f"export {name}={shlex.quote(value)}")
    lines.append(f"cd {shlex.quote(str(cwd))} || exit 96")
    if stderr_to_console:
        lines.append("exec 2>/dev/console")
    lines.append("exec " + " ".join(shlex.quote(a) for a in argv))
    return "\n".join(lines) + "\n"


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _float_file(path: Path) -> float | None:
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _choose_mode(iface: str, mode: str | None) -> str:
    mode = mode or os.environ.get("GEAR_CANENV", "auto")
    if mode not in ("auto", "native", "uml"):
        raise ValueError(f"GEAR_CANENV/mode must be auto, native or uml, not {mode!r}")
    if mode == "auto":
        return "native" if host_has_can(iface) else "uml"
    if mode == "native" and not host_has_can(iface):
        raise CanEnvError(
            f"no vcan: the host kernel has no CAN interface {iface} and none could be made "
            "(needs CONFIG_CAN/CONFIG_CAN_VCAN, root for 'ip link add', kmod for modprobe)"
        )
    return mode


def run_with_vcan(
    argv: Sequence[str],
    *,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    iface: str | Sequence[str] = "vcan0",
    timeout_s: float = 600.0,
    mode: str | None = None,
    mem: str | None = None,
    workdir: str | os.PathLike[str] | None = None,
    live_stderr: bool = False,
    quiet: bool = False,
    host_nice: int | None = None,
) -> CompletedRun:
    """Run ``argv`` where the CAN interface(s) ``iface`` exist and are up; wait for it to end.

    Natively (host kernel has CAN) this is ``subprocess.run`` with the output captured. Otherwise the
    command runs inside user-mode Linux with the same files, ``cwd`` and ``env`` (default: this
    process's environment, plus GUEST_ENV_DEFAULTS where unset), and a line on stderr says so.
    ``workdir``: host folder for the UML job files (default: a fresh temporary folder, removed after);
    ``live_stderr``: inside UML, send the command's stderr to this process's stderr as it comes
    (progress bars) instead of capturing it. ``mode``: "auto" (default, or GEAR_CANENV), "native", "uml".
    ``host_nice`` (or GEAR_UML_NICE): run the UML kernel at this host nice value (negative needs
    root), so that load elsewhere on the host disturbs timing figures inside the guest less.

    Raises CanEnvError when no CAN environment can be made (the message names what to install), and
    CanEnvTimeout after ``timeout_s`` (the guest is killed; ``partial`` keeps the output so far).
    The command's own failure is not an exception: see ``returncode``.
    """
    argv = tuple(str(a) for a in argv)
    if not argv:
        raise ValueError("run_with_vcan: empty argv")
    ifaces = [iface] if isinstance(iface, str) else list(iface)
    for name in ifaces:
        _check_iface(name)
    workdir_cwd = Path(cwd) if cwd is not None else Path.cwd()
    env_map = dict(os.environ if env is None else env)
    _check_program(argv[0], workdir_cwd, env_map)
    chosen = _choose_mode(ifaces[0], mode)
    forced_uml = (mode or os.environ.get("GEAR_CANENV", "auto")) == "uml"
    start = time.monotonic()

    if chosen == "native":
        for name in ifaces[1:]:
            if not host_has_can(name):
                raise CanEnvError(f"no vcan: could not create {name} on this host")
        try:
            proc = subprocess.run(
                argv,
                cwd=workdir_cwd,
                env=env_map,
                stdin=subprocess.DEVNULL,
                capture_output=True,
                timeout=timeout_s,
            )
        except subprocess.TimeoutExpired as exc:
            partial = CompletedRun(
                argv,
                -9,
                (exc.stdout or b"").decode(errors="replace"),
                (exc.stderr or b"").decode(errors="replace"),
                False,
                0.0,
                time.monotonic() - start,
            )
            raise CanEnvTimeout(f"{argv[0]} did not finish within {timeout_s:g} s", partial) from None
        except FileNotFoundError as exc:
            raise CanEnvError(f"cannot run {argv[0]}: {exc.strerror}") from None
        return CompletedRun(
            argv,
            proc.returncode,
            proc.stdout.decode(errors="replace"),
            proc.stderr.decode(errors="replace"),
            False,
            0.0,
            time.monotonic() - start,
        )

    uml = uml_binary()
    _uml_modules_dir(uml)
    preload = str(xstate_shim()) if _needs_xstate_shim() else ""
    for name, value in GUEST_ENV_DEFAULTS.items():
        env_map.setdefault(name, value)
    env_map.setdefault("PATH", os.environ.get("PATH", "/usr/bin:/bin"))

    own_dir = workdir is None
    job = Path(tempfile.mkdtemp(prefix="gear-uml-")) if workdir is None else Path(workdir).resolve()
    job.mkdir(parents=True, exist_ok=True)
    if not re.match(r"^[A-Za-z0-9_./+-]+$", str(job)):
        raise CanEnvError(f"the UML job folder {job} must not contain spaces or shell characters")
    for stale in (
        "status",
        "status.tmp",
        "stdout",
        "stderr",
        "t_ready",
        "t_init",
        "init.log",
        "uptime_ready",
    ):
        (job / stale).unlink(missing_ok=True)
    (job / "job.sh").write_text(
        _job_script(argv, workdir_cwd.resolve(), env_map, stderr_to_console=live_stderr)
    )
    init = INIT_SCRIPT
    if not os.access(init, os.X_OK):  # an install that dropped the exec bit: boot a copy
        init = job / INIT_SCRIPT.name
        shutil.copyfile(INIT_SCRIPT, init)
        init.chmod(0o755)
    umid = f"gear-{os.getpid()}-{os.urandom(4).hex()}"
    uml_mem = mem or os.environ.get("GEAR_UML_MEM", "1024M")
    nice = host_nice if host_nice is not None else int(os.environ.get("GEAR_UML_NICE", "0") or 0)
    kernel_args = [
        *(["nice", "-n", str(nice)] if nice else []),
        str(uml),
        f"mem={uml_mem}",
        "rootfstype=hostfs",
        "rootflags=/",
        "rw",
        f"init={init}",
        f"umid={umid}",
        f"uml_dir={job}",
        "con=null",
        "ssl=null",
        "con0=null,fd:1",  # replaced below by the live pipe when live_stderr
        "quiet" if not live_stderr else "loglevel=3",
        f"GEAR_JOB={job}",
        # The kernel splits its command line on spaces, so several names travel comma-separated.
        "GEAR_IFACE=" + ",".join(ifaces),
    ]
    # UML's own process: its memory file goes to /dev/shm (tmpfs) unless TMPDIR says otherwise, so
    # the caller's TMPDIR (maybe a disk) is kept for the guest's job only.
    host_env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "TMPDIR", "TMP", "TEMP")}
    if preload:
        host_env["LD_PRELOAD"] = preload
    if not quiet:
        print(
            f"sil.canenv: {'GEAR_CANENV/mode is uml' if forced_uml else 'this kernel has no CAN'}; running "
            f"{Path(argv[0]).name} inside user-mode Linux "
            f"({uml.name}, {uml_mem}, {', '.join(ifaces)})",
            file=sys.stderr,
        )
    console_path = job / "console.log"
    live_r, live_w = os.pipe() if live_stderr else (-1, -1)
    if live_stderr:
        # the guest console goes through a pipe to this process's stderr (UML's own start-up
        # messages stay in console.log)
        kernel_args[kernel_args.index("con0=null,fd:1")] = f"con0=null,fd:{live_w}"
    t_launch_wall = time.time()
    with open(console_path, "wb") as console:
        uml_proc = subprocess.Popen(
            kernel_args,
            stdin=subprocess.DEVNULL,
            stdout=console,
            stderr=subprocess.STDOUT,
            env=host_env,
            start_new_session=True,
            pass_fds=(live_w,) if live_stderr else (),
        )
        forwarder = None
        if live_stderr:
            os.close(live_w)
            forwarder = threading.Thread(target=_forward_console, args=(live_r,), daemon=True)
            forwarder.start()
        try:
            uml_proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _kill_group(uml_proc)
            partial = _collect(argv, job, t_launch_wall, start, -9)
            if own_dir:
                shutil.rmtree(job, ignore_errors=True)
            raise CanEnvTimeout(
                f"{Path(argv[0]).name} inside user-mode Linux did not finish within {timeout_s:g} s; "
                "the guest was killed (output so far kept)",
                partial,
            ) from None
        except BaseException:
            _kill_group(uml_proc)
            if own_dir:
                shutil.rmtree(job, ignore_errors=True)
            raise
        finally:
            # UML's helper processes share its process group; none may outlive the guest.
            try:
                os.killpg(uml_proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    if forwarder is not None:
        forwarder.join(timeout=5)
    status_text = _read(job / "status").strip()
    result = _collect(argv, job, t_launch_wall, start, int(status_text) if status_text.isdigit() else -1)
    init_log = _read(job / "init.log")
    if own_dir:
        shutil.rmtree(job, ignore_errors=True)
    if not status_text:
        raise CanEnvError(
            f"user-mode Linux ended (exit {uml_proc.returncode}) without the job's exit status; console:\n"
            + "\n".join(result.console.splitlines()[-15:])
        )
    if result.returncode in (_INIT_MODULE_FAILED, _INIT_IFACE_FAILED) and "uml_init:" in init_log:
        raise CanEnvError(
            "no vcan inside user-mode Linux: "
            + init_log.strip().splitlines()[-1].removeprefix("uml_init: ")
            + " (install Debian's user-mode-linux and kmod)"
        )
    return result


_CONSOLE_NOISE = ("Powering off.", "reboot: System halted")


def _forward_console(fd: int) -> None:
    """Copies the guest console (a tty: CR LF line ends) to stderr, less the power-off lines."""
    with os.fdopen(fd, "rb", buffering=0) as pipe:
        pending = b""
        while chunk := pipe.read(4096):
            pending += chunk.replace(b"\r\n", b"\n")
            *lines, pending = pending.split(b"\n")
            for line in lines:
                text = line.decode(errors="replace").rstrip("\r")
                if text not in _CONSOLE_NOISE:
                    sys.stderr.write(text + "\n")
            # a progress bar redraws with CR and no LF: pass it on as it comes (a CR that ends the
            # chunk may be the first half of a CR LF: it waits for the next chunk)
            body = pending[:-1] if pending.endswith(b"\r") else pending
            if b"\r" in body:
                head, _, rest = body.rpartition(b"\r")
                pending = rest + pending[len(body) :]
                sys.stderr.write(head.decode(errors="replace") + "\r")
            sys.stderr.flush()
        text = pending.decode(errors="replace").rstrip("\r")
        if text.strip() and text not in _CONSOLE_NOISE:
            sys.stderr.write(text + "\n")


def _collect(argv: tuple[str, ...], job: Path, t_launch_wall: float, start: float, rc: int) -> CompletedRun:
    ready = _float_file(job / "t_ready")
    return CompletedRun(
        argv=argv,
        returncode=rc,
        stdout=_read(job / "stdout"),
        stderr=_read(job / "stderr"),
        used_uml=True,
        boot_s=(ready - t_launch_wall) if ready is not None else 0.0,
        wall_s=time.monotonic() - start,
        console=_read(job / "console.log"),
    )
