"""Forged frames at scale: random payloads at each of our IDs in lock-step, none applied.

For each of our frames (GearPlantState ``state`` and GearCommand ``command`` to the firmware,
GearTorqueCmd ``torque`` and GearStatus ``status`` to the plant side, the SIL tick ``tick``) one
lock-step run of the paper's loop (GPC, float, engaged at tau 2) with ``--frames`` random 8-byte
payloads (default 10^6) sent at that ID from a second node, ``--per-sample`` of them per sample,
candump beside it. The figures, per ID, against the E2E scheme's theory (README, "The CAN contract"):

- forged frames on the bus (candump) and the receiver's counts by cause;
- CRC passes: forged frames that the CRC let through (every CRC reject is a forgery: our own frames
  are never corrupted here), against N / 256;
- accepted forgeries, attributed exactly: at the plant side online (the runner knows the payloads
  its injector sent: ``forged_accepted``, ``forged_applied``, ``forged_status_accepted``), for the
  tick from the firmware's counts (ticks taken against ticks sent), and at the firmware by a replay
  of the candump log through the Python E2E receiver (sil.contract: the firmware's rules), which
  must reproduce the firmware's own counts cause by cause before its attribution is used. An
  accepted forgery is *applied* only where it can act: a torque frame the actuator applies, a state
  or command frame accepted while its channel is OK (the controller runs only then), a tick taken;
  one accepted while the channel is LOST (references reset, any counter passes: 2^-8 x P(range))
  only holds the channel from resuming;
- real frames the flood cost: a forgery that passes the CRC with a wrong counter moves the
  counter reference (the contract's resynchronisation), so our next frame is a jump.

Runs inside user-mode Linux where this kernel has no CAN (one boot for all IDs); the analysis runs
here. Writes bench_forgery.json under --out.

    .venv/bin/python tests/bench/bench_forgery.py [--frames 1000000] [--per-sample 16] [--ids state,...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

IDS = ("state", "command", "torque", "status", "tick")
SEED = 1  # campaign.run_scenario's fault_seed


def _fault(frame: str, samples: int, per_sample: int) -> Any:
    from sil.bus import campaign
    from sil.bus.faults import Fault

    return Fault("forge_random", frame, start=campaign.AT, samples=samples, per_sample=per_sample)


def _duration_tau(samples: int) -> float:
    from sil.bus import campaign
    from sil.model.plant import SAMPLE_TIME

    return (campaign.AT + samples + 300) * SAMPLE_TIME


# ------------------------------------------------------------------------------- inside the guest


def inner(args: argparse.Namespace) -> int:
    from sil.bus import campaign

    out = Path(args.out)
    samples = math.ceil(args.frames / args.per_sample)
    for frame in args.ids.split(","):
        t0 = time.monotonic()
        sc = campaign.Scenario(
            f"{frame} forged at scale", "random payloads", (_fault(frame, samples, args.per_sample),)
        )
        d = out / frame
        campaign.run_scenario(sc, d, Path(args.build), duration=_duration_tau(samples))
        (d / "wall.json").write_text(json.dumps({"wall_s": time.monotonic() - t0}))
        print(f"bench_forgery: {frame}: {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    return 0


# ------------------------------------------------------------------------------- analysis (here)


def _p_range(layout: Any, skip: tuple[str, ...]) -> float:
    p = 1.0
    for s in layout.signals.values():
        if s.name not in skip:
            p *= (s.raw_max - s.raw_min + 1) / float(1 << s.length)
    return p


def theory(frame: str) -> dict[str, float]:
    """Stage probabilities of a random payload at a synchronised receiver of ``frame``."""
    from sil.bus.supervisor import DriverConfig, residual_acceptance
    from sil.contract import dbc
    from sil.contract.hot import HotCodec

    hot = HotCodec()
    e2e = (dbc.CRC_SIGNAL, dbc.COUNTER_SIGNAL)
    if frame == "torque":
        t = residual_acceptance(hot, DriverConfig().answer_window)
        return {k: t[k] for k in ("crc", "counter", "range", "answer", "all")}
    seq = 2.0**-12
    if frame == "state":
        p = {"range": _p_range(hot.state, (*e2e, "SampleCounter")), "sequence": seq}
    elif frame == "command":
        p = {"range": _p_range(hot.command, (*e2e, "CommandSequence")), "sequence": seq}
    elif frame == "tick":
        p = {"sequence": seq}  # the tick number must be the last + 1; no range
    else:
        p = {}  # the status frame: CRC and counter only (its pages use all 64 bits)
    p = {"crc": 2.0**-8, "counter": 2.0**-4, **p}
    p["all"] = math.prod(p.values())
    if "range" in p:
        p["lost"] = p["crc"] * p["range"]  # while LOST: references reset, any counter passes
    return p


def forged_payloads(frame: str, samples: int, per_sample: int) -> set[bytes]:
    """The injector's random payloads (drawn from the seed alone, as in the run)."""
    from sil.bus import campaign
    from sil.bus.faults import Injector
    from sil.contract.hot import HotCodec

    inj = Injector([_fault(frame, samples, per_sample)], HotCodec(), seed=SEED)
    return {d for k in range(campaign.AT, campaign.AT + samples) for _, d in inj.forgeries(k)}


def replay(d: Path, frame: str, forged: set[bytes]) -> dict[str, Any]:
    """The firmware's receiver of ``frame`` replayed over the frames the runner sent (frames.log:
    its own and its injector node's, in the order sent, which is the order the firmware receives
    them on vcan; candump, beside it, drops frames under this flood in the guest): per frame its
    cause and the channel state after it; a step at every tick (every tick is ours in these runs)."""
    import can

    from sil.contract import dbc
    from sil.contract.codec import FrameReceiver
    from sil.contract.e2e import Cause, Channel, Supervision

    rx = FrameReceiver()
    msg = rx.codec.db.get_message_by_name({"state": dbc.STATE, "command": dbc.COMMAND}[frame])
    fid = msg.frame_id
    tick_id = rx.codec.db.get_message_by_name(dbc.TICK).frame_id
    ch = rx.channels[fid] = Channel(
        rx.codec.data_id(fid),
        timeout_steps=int(dbc.message_attribute(msg.name, "E2E_TimeoutMs")) // 10,
        resume_frames=int(dbc.message_attribute(msg.name, "E2E_ResumeFrames")),
        sequence=rx.codec.sequence(fid),
    )
    res: dict[str, Any] = {
        "forged_seen": 0,
        "forged_by_cause": {},
        "forged_accepted": 0,
        "forged_accepted_ok": 0,
        "forged_accepted_not_ok": 0,
        "forged_crc_pass_at_reset": 0,
        "forged_accepted_at_reset": 0,
        "real_seen": 0,
        "real_rejected_by_cause": {},
        "lost_events": 0,
    }
    for m in can.io.CanutilsLogReader(str(d / "frames.log")):
        if m.is_error_frame or m.is_rx:
            continue  # the frames the runner's two nodes sent, in the order they were sent
        if m.arbitration_id == tick_id:
            before = ch.state
            ch.step()
            res["lost_events"] += int(before is not Supervision.LOST and ch.state is Supervision.LOST)
            continue
        if m.arbitration_id != fid:
            continue
        data = bytes(m.data)
        is_forged = data in forged
        at_reset = ch.monitor.last is None  # a LOST channel forgot its references: any counter passes
        n_acc = ch.accepted
        try:
            rx.accept(fid, data)
        except Exception:  # noqa: BLE001 - the typed errors of the checked receiver; the cause is counted
            pass
        accepted = ch.accepted > n_acc
        cause = "accepted" if accepted else ch.last_reject.name.lower()
        if is_forged:
            res["forged_seen"] += 1
            res["forged_by_cause"][cause] = res["forged_by_cause"].get(cause, 0) + 1
            if at_reset and cause != "crc":
                res["forged_crc_pass_at_reset"] += 1
                res["forged_accepted_at_reset"] += int(accepted)
            if accepted:
                res["forged_accepted"] += 1
                key = "forged_accepted_ok" if ch.state is Supervision.OK else "forged_accepted_not_ok"
                res[key] += 1
        else:
            res["real_seen"] += 1
            if not accepted:
                res["real_rejected_by_cause"][cause] = res["real_rejected_by_cause"].get(cause, 0) + 1
    res["counts"] = {c.name.lower(): n for c, n in ch.counts.items() if c is not Cause.NONE}
    res["accepted"] = ch.accepted
    return res


def _band(n: int, p: float) -> tuple[float, float, float]:
    """Expected count of a binomial(n, p) and its 4-sigma band."""
    mu = n * p
    sd = math.sqrt(n * p * (1.0 - p))
    return mu, max(0.0, mu - 4.0 * sd), mu + 4.0 * sd


def analyse(d: Path, frame: str, n: int, samples: int, per_sample: int) -> dict[str, Any]:
    fw = json.loads((d / "firmware_stats.json").read_text())
    run = json.loads((d / "run.json").read_text())
    sc = json.loads((d / "scenario.json").read_text())
    rc = run.get("counts", {})
    th = theory(frame)
    r: dict[str, Any] = {
        "frame": frame,
        "forged_sent": n,
        "samples": samples,
        "per_sample": per_sample,
        "run_error": sc.get("error"),
        "candump": sc.get("candump"),
        "theory": th,
        "firmware_kernel_drops": fw.get("kernel_drops"),
        "firmware_dropped_rx": fw.get("dropped_rx"),
        "wall_s": json.loads((d / "wall.json").read_text())["wall_s"] if (d / "wall.json").exists() else None,
    }
    if frame in ("state", "command"):
        rep = replay(d, frame, forged_payloads(frame, samples, per_sample))
        fw_counts = {k: int(v) for k, v in fw[f"{frame}_rejects"].items()}
        mine = {k: int(rep["counts"].get(k, 0)) for k in fw_counts}
        agree = mine == fw_counts and (frame != "state" or rep["accepted"] == fw["app"]["state_accepted"])
        r.update(replay=rep, firmware_counts=fw_counts, replay_agrees=agree)
        crc_rejects = fw_counts["crc"]
        accepted, applied = rep["forged_accepted"], rep["forged_accepted_ok"]
        r["accepted_at_reset"] = rep["forged_accepted_at_reset"]
        r["forged_seen"] = rep["forged_seen"]
        r["real_frames_rejected"] = sum(rep["real_rejected_by_cause"].values())
        r["lost_events"] = rep["lost_events"]
        n_reset = rep["forged_crc_pass_at_reset"]
        r["at_reset"] = {
            "crc_passes": n_reset,
            "accepted": rep["forged_accepted_at_reset"],
            "expected": n_reset * th["range"],
        }
    elif frame == "torque":
        drv = run.get("driver", {})
        crc_rejects = int(drv.get("crc", 0))
        accepted, applied = int(rc.get("forged_accepted", 0)), int(rc.get("forged_applied", 0))
        r["accepted_at_reset"] = int(rc.get("forged_accepted_at_reset", 0))
        r["driver"] = drv
        r["foreign_answers"] = int(rc.get("foreign_answers", 0))
    elif frame == "status":
        st = run.get("status_channel", {})
        crc_rejects = int(st.get("crc", 0))
        accepted, applied = int(rc.get("forged_status_accepted", 0)), 0  # status drives nothing
        r["status_channel"] = st
    else:  # tick
        crc_rejects = None
        taken = int(fw.get("ticks", 0))
        sent = int(rc.get("ticks_sent", 0))
        accepted = applied = max(0, taken - sent - 1)  # - 1: the firmware's own first step (its hello)
        r.update(ticks_taken=taken, ticks_sent=sent, tick_rejected=int(fw.get("tick_rejected", 0)))
    if crc_rejects is not None:
        r["crc_passes"] = n - crc_rejects
        r["crc_passes_expected_band"] = _band(n, th["crc"])
    r["accepted"] = accepted
    r["applied"] = applied
    r["accepted_expected"] = n * th["all"]
    return r


def outer(args: argparse.Namespace) -> int:
    from sil.bus import canenv

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    build = Path(args.build).resolve()
    if not (build / "firmware/port/linux/gear_fw_float").exists():
        print(
            f"bench_forgery: {build}/firmware/port/linux/gear_fw_float is not built (./gear build)",
            file=sys.stderr,
        )
        return 2
    samples = math.ceil(args.frames / args.per_sample)
    n = samples * args.per_sample
    ids = args.ids.split(",")
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    if not args.analyse_only:
        run = canenv.run_with_vcan(
            [sys.executable, str(Path(__file__).resolve()), "--inner", "--out", str(out),
             "--build", str(build), "--frames", str(args.frames), "--per-sample", str(args.per_sample),
             "--ids", args.ids],
            cwd=ROOT,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            timeout_s=len(ids) * 3600,
            live_stderr=True,
            mem="4G",
        )  # fmt: skip
        if run.returncode != 0:
            print(f"bench_forgery: the runs failed ({run.returncode})\n{run.stderr[-3000:]}", file=sys.stderr)
            return 1
    results = [analyse(out / f, f, n, samples, args.per_sample) for f in ids if (out / f).exists()]
    doc = {
        "meta": {
            "host_kernel": platform.release(),
            "host_load_avg_1min": [load0, os.getloadavg()[0]],
            "wall_s": time.monotonic() - t0,
            "command": " ".join(sys.argv),
        },
        "results": results,
    }
    (out / "bench_forgery.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(f"bench_forgery: {n:,} random payloads per ID, {args.per_sample} per sample, lock-step")
    print(f"  {'ID':8s} {'sent':>9s} {'CRC pass':>9s} {'expected (4 sd)':>17s} {'accepted':>8s} "
          f"{'expected':>8s} {'at reset':>8s} {'applied':>7s} {'run':>5s}")  # fmt: skip
    print("  (accepted: at synchronised references; at reset: the first frames after a LOST, any counter)")
    ok = True
    for r in results:
        band = r.get("crc_passes_expected_band")
        crc = "-" if band is None else f"{r['crc_passes']:,}"
        exp = "-" if band is None else f"{band[0]:,.0f} ({band[1]:,.0f}-{band[2]:,.0f})"
        reset = r.get("accepted_at_reset", 0)
        print(f"  {r['frame']:8s} {r.get('forged_seen', n):>9,} {crc:>9s} {exp:>17s} "
              f"{r['accepted'] - reset:>8d} {r['accepted_expected']:>8.3f} {reset:>8d} {r['applied']:>7d} "
              f"{'ok' if r['run_error'] is None else 'ERROR':>5s}")  # fmt: skip
        if "replay" in r:
            rep = r["replay"]
            print(f"           replay agrees with the firmware's counts: {r['replay_agrees']}; "
                  f"forged by cause {rep['forged_by_cause']}; "
                  f"real frames rejected {r['real_frames_rejected']} {rep['real_rejected_by_cause']}; "
                  f"LOST {r['lost_events']} times; with the references reset "
                  f"{r['at_reset']['accepted']} of {r['at_reset']['crc_passes']} CRC passes accepted "
                  f"(expected {r['at_reset']['expected']:.1f}), {rep['forged_accepted_not_ok']} accepted "
                  f"while not OK, {rep['forged_accepted_ok']} while OK")  # fmt: skip
            ok &= bool(r["replay_agrees"])
        if r["frame"] == "tick":
            print(
                f"           ticks taken {r['ticks_taken']}, sent {r['ticks_sent']}, "
                f"refused {r['tick_rejected']}"
            )
        ok &= r["applied"] == 0 and r["run_error"] is None
        ok &= band is None or band[1] <= r["crc_passes"] <= band[2]
    print(f"  JSON: {out / 'bench_forgery.json'}")
    return 0 if ok else 1


def main() -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--out", default=str(ROOT / "out" / "bench" / "forgery"), help="output directory")
    p.add_argument("--build", default=os.environ.get("GEAR_BUILD", str(ROOT / "build")), help="host build")
    p.add_argument("--frames", type=int, default=1_000_000, help="random payloads per ID")
    p.add_argument("--per-sample", type=int, default=16, help="forged frames per sample")
    p.add_argument("--ids", default=",".join(IDS), help="comma-separated, of: " + ", ".join(IDS))
    p.add_argument("--analyse-only", action="store_true", help="only the analysis of the runs under --out")
    p.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    bad = [f for f in args.ids.split(",") if f not in IDS]
    if bad or not (1 <= args.frames <= 10**8 and 1 <= args.per_sample <= 64):
        p.error(f"--ids must be of {IDS} (got {bad}), --frames in [1, 1e8], --per-sample in [1, 64]")
    return inner(args) if args.inner else outer(args)


if __name__ == "__main__":
    sys.exit(main())
