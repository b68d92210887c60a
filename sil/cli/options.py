"""Option groups shared by the subcommands, with their defaults taken from the code they configure.

Each option is declared once here against the dataclass field it sets (:func:`field_option`), so
its default is the field's default and a refused value can be reported against the option that
gave it: :func:`option_for` maps a ParameterError's parameter name back to the option string.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Any

from sil.bus.runner import MODES, RunConfig
from sil.core import TUNING_FIELDS
from sil.model.actuator import PRESETS, ActuatorParams
from sil.model.plant import GearParams, IntegratorConfig
from sil.scenario import CONTROLLERS, NUMERICS, Scenario, Timing

#: parameter (dataclass field) name -> the option that sets it, filled as options are declared.
_OPTION_OF: dict[str, str] = {}


class Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown on every option that has one (taken from the code), unless its help already
    says it; nothing for required options, flags and options whose absence means "the firmware's"."""

    def __init__(self, prog: str) -> None:
        width = min(110, os.get_terminal_size().columns) if os.isatty(1) else 110
        super().__init__(prog, max_help_position=34, width=width)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False) or "default" in text:
            return text
        return super()._get_help_string(action) or text


def _default(cls: type, name: str) -> Any:
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise KeyError(name)


def field_option(
    group: Any, flag: str, cls: type, name: str, help: str, *, param: str | None = None, **kw: Any
) -> None:
    """``flag`` sets ``cls.name``: its default is the field's, and ParameterErrors about the
    parameter ``param`` (default: the field name) are reported against ``flag``."""
    kw.setdefault("default", _default(cls, name))
    if "type" not in kw and "choices" not in kw and "action" not in kw:
        kw["type"] = type(kw["default"])
    _OPTION_OF[param or name] = flag
    group.add_argument(flag, dest=kw.pop("dest", name), help=help, **kw)


def register_parser(parser: argparse.ArgumentParser) -> None:
    """Every option of ``parser`` and its subparsers reports against itself: dest -> option string
    (for parameters not declared with field_option, whose name is the option's dest)."""
    for action in parser._actions:  # noqa: SLF001 - argparse has no public walk of its actions
        longs = [o for o in action.option_strings if o.startswith("--")]
        if longs and action.dest not in _OPTION_OF:
            _OPTION_OF[action.dest] = longs[0]
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for sub in action.choices.values():
                register_parser(sub)


def option_for(param: str | None) -> str | None:
    """The option that sets the parameter ``param``, if one does."""
    return _OPTION_OF.get(param or "")


def float_or_inf(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


class _AppendReplacingDefault(argparse.Action):
    """``append``, except that the first use replaces the default instead of adding to it."""

    def __call__(
        self, parser: argparse.ArgumentParser, ns: argparse.Namespace, value: Any, opt: Any = None
    ) -> None:
        seen = f"_{self.dest}_given"
        items = list(getattr(ns, self.dest)) if getattr(ns, seen, False) else []
        items.append(value)
        setattr(ns, self.dest, tuple(items))
        setattr(ns, seen, True)


def _steps_text(steps: Any) -> str:
    return " ".join(f"{t:g}:{w:g}" for t, w in steps) or "none"


def reference_step(text: str) -> tuple[float, float]:
    try:
        t, w = text.split(":")
        return float(t), float(w)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not TAU:W: {text!r}") from None


def add_scenario(p: argparse.ArgumentParser, *, controller: bool = True) -> None:
    g = p.add_argument_group("scenario (tau units; one sample is 0.01 tau)")
    if controller:
        field_option(
            g,
            "--controller",
            Scenario,
            "controller",
            "controller engaged at --engage",
            choices=tuple(CONTROLLERS),
        )
    field_option(g, "--numeric", Scenario, "numeric", "numeric build of the firmware", choices=NUMERICS)
    g.add_argument(
        "--fe", dest="f_e", type=float, default=GearParams().f_e, help="excitation amplitude f_e of eq. (11)"
    )
    field_option(g, "--engage", Scenario, "engage", "the controller is engaged at this tau", type=float)
    field_option(g, "--duration", Scenario, "duration", "length of the run in tau", type=float)
    field_option(
        g, "--reference", Scenario, "reference", "reference w (GearCommand) from the start", type=float
    )
    steps = _default(Scenario, "reference_steps")
    g.add_argument(
        "--reference-step",
        dest="reference_steps",
        type=reference_step,
        action=_AppendReplacingDefault,
        default=steps,
        metavar="TAU:W",
        help=f"w changes to W at TAU (repeat for several; default {_steps_text(steps)}: the paper's switch)",
    )
    _OPTION_OF["reference step value"] = _OPTION_OF["reference step time"] = "--reference-step"


def add_integrator(
    p: argparse.ArgumentParser, default: IntegratorConfig | None = None, *, h: bool = False
) -> None:
    d = default or IntegratorConfig()
    g = p.add_argument_group("plant integrator")
    g.add_argument("--method", choices=("rk4", "euler"), default=d.method, help="integration scheme")
    _OPTION_OF["method"] = "--method"
    if h:
        g.add_argument("--h", type=float, default=d.h, help="Euler step / RK4 sample length (tau units)")
        _OPTION_OF["h"] = "--h"
    g.add_argument("--substeps", type=int, default=d.substeps, help="RK4 steps per sample (ignored by Euler)")
    _OPTION_OF["substeps"] = "--substeps"


def integrator_from(args: argparse.Namespace) -> IntegratorConfig:
    kw: dict[str, Any] = {"method": args.method, "substeps": args.substeps}
    if hasattr(args, "h"):
        kw["h"] = args.h
    return IntegratorConfig(**kw)


#: The actuator's options: field -> (help, type). Unset = the chosen preset's value.
_ACTUATOR_OPTIONS: dict[str, tuple[str, Any]] = {
    "delay": ("transport delay (tau)", float),
    "dynamics": ("first_order (a current loop) or second_order (a servo-valve)", str),
    "bandwidth_hz": (
        "first-order lag bandwidth, cycles per tau (= Hz on the rig); inf = no lag",
        float_or_inf,
    ),
    "natural_hz": ("second-order lag natural frequency (Hz on the rig)", float),
    "damping": ("second-order lag damping ratio", float),
    "rate_limit": ("slew limit, u per tau; inf = none", float_or_inf),
    "u_max": ("force limit |u|", float),
    "deadband": ("dead zone around zero (|u| below it gives no force)", float),
    "hysteresis": ("half-width of a play (backlash) operator on the target; 0 = none", float),
    "dac_lsb": ("a DAC coarser than the torque frame's 1e-5; 0 = none", float),
    "pieces": ("pieces per sample of the lag's output seen by the plant", int),
}


def _preset_text(name: str) -> str:
    p = ActuatorParams.preset("magnetic")
    q = ActuatorParams.preset("hydraulic")
    return f"magnetic {getattr(p, name)!s}, hydraulic {getattr(q, name)!s}"


def add_actuator(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "actuator (tau units; one tau runs in 1 s on the rig): a preset, each field overridable"
    )
    g.add_argument(
        "--actuator",
        choices=tuple(PRESETS),
        default="magnetic",
        help="the driver (sources in sil/model/actuator.py)",
    )
    for name, (text, typ) in _ACTUATOR_OPTIONS.items():
        flag = "--act-" + name.replace("_", "-")
        g.add_argument(
            flag,
            dest=f"act_{name}",
            type=typ,
            default=None,
            help=f"{text} (default: the preset's: {_preset_text(name)})",
        )
        _OPTION_OF[name] = flag
    field_option(
        g,
        "--apply-offset",
        Timing,
        "apply_offset",
        "lock-step: the torque frame's arrival inside its sample",
        type=float,
    )


def actuator_from(args: argparse.Namespace) -> ActuatorParams:
    over = {name: v for name in _ACTUATOR_OPTIONS if (v := getattr(args, f"act_{name}")) is not None}
    return ActuatorParams.preset(args.actuator, **over)


def _firmware_defaults() -> dict[str, float] | None:
    """The firmware's own defaults (gear_ctrl_default_cfg, through the core library), when built."""
    try:
        from sil.core import Core

        cfg = Core("float").default_config()
    except Exception:  # noqa: BLE001 - the help still works without a build
        return None
    return {k: float(getattr(getattr(cfg, part), name)) for k, (part, name) in TUNING_FIELDS.items()}


_TUNING_HELP = {
    "gpc_d": ("GPC model delay d (samples)", int),
    "gpc_lambda": ("GPC control weight lambda (the paper's alpha)", float),
    "gpc_x_gain": ("GPC outer x loop (1/tau); 0 = the paper's law", float),
    "gpc_constrained": ("1: GPC with |u| <= u_max, |du| <= du_max over the horizon (a QP)", int),
    "gpc_u_max": ("GPC torque limit u_max", float),
    "gpc_du_max": ("GPC limit on the torque change per sample du_max", float),
    "gpc_qp_iter_max": ("GPC QP budget per step", int),
    "smc_k": ("SMC reaching gain k", float),
    "smc_phi": ("SMC boundary layer phi", float),
}


def add_tuning(p: argparse.ArgumentParser) -> None:
    fw = _firmware_defaults()
    g = p.add_argument_group(
        "controller tuning (passed to gear_fw; unset = the firmware's gear_ctrl_default_cfg"
        + (")" if fw else ", shown once the core is built)")
    )
    for key, (text, typ) in _TUNING_HELP.items():
        shown = f"{text}; firmware default {fw[key]:g}" if fw else text
        flag = "--" + key.replace("_", "-")
        g.add_argument(flag, dest=key, type=typ, default=None, help=shown)
        _OPTION_OF[key] = flag


def tuning_from(args: argparse.Namespace) -> dict[str, float]:
    return {k: getattr(args, k) for k in TUNING_FIELDS if getattr(args, k, None) is not None}


def add_bus(p: argparse.ArgumentParser, *, mode: bool) -> None:
    g = p.add_argument_group("bus")
    field_option(g, "--iface", RunConfig, "iface", "CAN interface")
    if mode:
        field_option(g, "--mode", RunConfig, "mode", "lock-step (deterministic) or real time", choices=MODES)
        field_option(
            g, "--rt-priority", RunConfig, "rt_priority", "real time: SCHED_FIFO priority (0: none)", type=int
        )
        field_option(
            g,
            "--stop-sending-at",
            RunConfig,
            "stop_sending_at",
            "real time: stop the state frames at this tau",
            type=float,
        )
    field_option(
        g,
        "--timeout-s",
        RunConfig,
        "timeout_s",
        "lock-step: wait this long for a torque frame (s)",
        type=float,
    )
    g.add_argument(
        "--build", type=Path, default=None, help="CMake build with the firmware ($GEAR_BUILD or build/)"
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--bus-only", action="store_true", help=argparse.SUPPRESS)


def scenario_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Scenario fields from the parsed options (the scenario group, actuator, integrator, tuning)."""
    kw: dict[str, Any] = {
        "numeric": args.numeric,
        "plant": GearParams(f_e=args.f_e),
        "engage": args.engage,
        "duration": args.duration,
        "reference": args.reference,
        "actuator": actuator_from(args),
        "timing": Timing(apply_offset=args.apply_offset),
        "integrator": integrator_from(args),
        "tuning": tuning_from(args),
    }
    kw["reference_steps"] = tuple(args.reference_steps)
    if hasattr(args, "controller"):
        kw["controller"] = args.controller
    return kw
