"""``qp-cobot identify-tool``: identify the tool (mass, centre of mass, F/T offsets) in
simulation and check the gravity compensation with it.

Procedure (all through the backend interface, as on a real robot):
  1. plan a D-optimal set of static wrist poses (kinematics only) and refuse it before any
     motion if it does not excite every parameter;
  2. for each pose: jerk-limited joint move (ruckig), hold, wait until still, average the
     raw F/T samples (≥ 0.5 s at the sensor rate);
  3. solve the 10-parameter least squares (:func:`qp_cobot.identification.identify_tool`);
  4. validate: ``--validate`` random static poses, different from the identification set;
     at each, the averaged reading compensated by :class:`~qp_cobot.wrench.WrenchPipeline`
     with the identified tool ((3.5)–(3.6)). ``identify_residual_n`` is the maximum over the
     poses of the norm ‖f_world_h‖ [N] of the averaged compensated force (the norm, which
     bounds every axis), ``identify_residual_nm`` the same for ‖τ_world_h‖ [N·m].

The simulated tool differs from the configured one (``--sim-mass-scale``, ``--sim-com-shift``)
so the figures show that identification works rather than reading the config back; the
true values are read from the simulator for evaluation only.

``--write`` stores the identified mass, com_in_sensor, force_offset and torque_offset in the
robot's config file by a targeted, atomic edit of its ``tool:`` block (temp file in the same
folder, validated by loading it, then ``os.replace``): every other line and comment of the
file is kept; the four lines get an "identified" comment. Without ``--write`` nothing is
written.
"""

from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import numpy as np

from ..config import ConfigError, load_robot_config
from ..fileio import atomic_write_text

#: Issue 3 acceptance figures (20 random static poses, sensor noise 0.1 N).
RESIDUAL_N_MAX = 0.3      # [N]
RESIDUAL_NM_MAX = 0.03    # [N·m]

DEFAULT_COM_SHIFT = (0.010, -0.008, 0.015)   # [m] sim tool's com minus the config's


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def measure_poses(rt, poses, average_s: float = 0.5, progress=None, label: str = "pose"):
    """Move to each pose (JointMove), hold still and average the raw F/T samples.

    Returns the list of :class:`~qp_cobot.identification.StaticMeasurement`. Raises
    RuntimeError when a move or a measurement does not complete.
    """
    from ..identification import StaticWrenchMeasurement
    from ..skills.motion import JointMove

    out = []
    for i, q in enumerate(poses):
        res = rt.run(JointMove(q, scale=0.5), max_time=30.0)
        if res.status != "done":
            raise RuntimeError(f"{label} {i}: move ended {res.status} ({res.reason})")
        skill = StaticWrenchMeasurement(q, average_s=average_s)
        res = rt.run(skill, max_time=10.0)
        if res.status != "done" or skill.result is None:
            raise RuntimeError(f"{label} {i}: measurement ended {res.status} ({res.reason})")
        m = skill.result
        if progress:
            progress(f"  {label} {i + 1:2d}/{len(poses)}: {m.n_samples} samples over "
                     f"{m.window_s:.2f} s, f_sensor = {np.round(m.force, 3).tolist()} N")
        out.append(m)
    return out


def compensated_residuals(tool, measurements, dt: float):
    """Averaged compensated wrench (world frame) per measurement with ``tool`` (ToolConfig):
    returns (f_world_h (N,3) [N], tau_world_h (N,3) [N·m])."""
    from ..backends.base import WrenchSample
    from ..wrench import WrenchPipeline

    fs, ts = [], []
    for k, m in enumerate(measurements):
        pipe = WrenchPipeline(tool)
        st = pipe.process(WrenchSample(t=0.0, force=m.force, torque=m.torque, seq=k),
                          m.R_world_sensor, dt)
        fs.append(st.f_world.copy())
        ts.append(st.tau_world.copy())
    return np.array(fs), np.array(ts)


def run_identification(robot: str, n_poses: int = 10, n_validate: int = 20, seed: int = 0,
                       mass_scale: float = 1.3, com_shift=DEFAULT_COM_SHIFT,
                       as_config: bool = False, average_s: float = 0.5,
                       cond_max: float | None = None, progress=_progress):
    """Identify the simulated tool of ``robot`` and validate the compensation.

    Returns (figures dict, ToolIdentification, RobotConfig). Raises IdentificationError
    (before any motion for a degenerate planned set, or after measuring).
    """
    from ..identification import (
        COND_MAX,
        IdentificationError,
        condition_number,
        degeneracy_advice,
        identify_tool,
        plan_pose_set,
        random_static_poses,
    )
    from ..robot_model import RobotModel
    from ..runtime import Runtime
    from ..sim import SimBackend

    cond_max = COND_MAX if cond_max is None else cond_max
    cfg = load_robot_config(robot)
    if n_poses < 4:
        raise IdentificationError("input", f"--poses {n_poses}: at least 4 poses needed "
                                           f"(10 unknowns, 6 equations per pose)")
    model = RobotModel(cfg)
    poses = plan_pose_set(model, n_poses, seed=seed)
    R_plan = [model.fk(q, "sensor")[:3, :3] for q in poses]
    cond_plan = condition_number(R_plan)
    if not cond_plan <= cond_max:
        diag, advice = degeneracy_advice(R_plan, cond_max=cond_max)
        raise IdentificationError("degenerate", f"planned pose set (condition number "
                                  f"{cond_plan:.1f}) does not excite every parameter: {diag}",
                                  "; ".join(advice), cond_plan)
    override = None
    if not as_config:
        override = {"mass": cfg.tool.mass * mass_scale,
                    "com_in_sensor": np.asarray(cfg.tool.com_in_sensor) + np.asarray(com_shift)}
    backend = SimBackend(cfg, seed=seed, tool_override=override)
    truth = backend.world.tool            # evaluation only
    rt = Runtime(backend)
    wall0 = time.perf_counter()
    progress(f"identify-tool on {cfg.name} (simulation): {n_poses} poses, condition number "
             f"{cond_plan:.2f}; simulated tool {truth.mass:.3f} kg, com "
             f"{np.round(truth.com_in_sensor * 1e3, 1).tolist()} mm "
             f"(config: {cfg.tool.mass:.3f} kg, "
             f"{np.round(cfg.tool.com_in_sensor * 1e3, 1).tolist()} mm)")
    meas = measure_poses(rt, poses, average_s, progress, "identification pose")
    ident = identify_tool([m.R_world_sensor for m in meas], [m.force for m in meas],
                          [m.torque for m in meas], cond_max=cond_max)
    progress(f"  identified: {ident!r}")

    val_poses = random_static_poses(model, n_validate, seed=seed + 1000, avoid=poses)
    progress(f"validation on {n_validate} random static poses ...")
    vmeas = measure_poses(rt, val_poses, average_s, progress, "validation pose")
    tool_id = ident.tool_config(cfg.tool)
    f_h, t_h = compensated_residuals(tool_id, vmeas, cfg.period)
    f_cfg, t_cfg = compensated_residuals(cfg.tool, vmeas, cfg.period)
    fn, tn = np.linalg.norm(f_h, axis=1), np.linalg.norm(t_h, axis=1)
    res_n, res_nm = float(fn.max()), float(tn.max())
    passed = res_n <= RESIDUAL_N_MAX and res_nm <= RESIDUAL_NM_MAX
    fig = {
        "robot": cfg.name,
        "poses": n_poses,
        "validation_poses": n_validate,
        "condition_number": ident.condition_number,
        "mass_kg": ident.mass,
        "com_in_sensor": ident.com_in_sensor.tolist(),
        "force_offset": ident.force_offset.tolist(),
        "torque_offset": ident.torque_offset.tolist(),
        "fit_rms_force_n": ident.rms_force_n,
        "fit_rms_torque_nm": ident.rms_torque_nm,
        "identify_residual_n": res_n,
        "identify_residual_nm": res_nm,
        "identify_residual_axis_max_n": float(np.abs(f_h).max()),
        "identify_residual_axis_max_nm": float(np.abs(t_h).max()),
        "identify_residual_rms_n": float(np.sqrt(np.mean(fn ** 2))),
        "identify_residual_rms_nm": float(np.sqrt(np.mean(tn ** 2))),
        "config_tool_residual_n": float(np.linalg.norm(f_cfg, axis=1).max()),
        "config_tool_residual_nm": float(np.linalg.norm(t_cfg, axis=1).max()),
        "residual_metric": "max over validation poses of the norm of the averaged "
                           "compensated force/torque, world frame",
        "true_mass_kg": float(truth.mass),
        "true_com_in_sensor": np.asarray(truth.com_in_sensor, float).tolist(),
        "mass_err_kg": float(ident.mass - truth.mass),
        "com_err_mm": float(np.linalg.norm(ident.com_in_sensor - truth.com_in_sensor) * 1e3),
        "force_offset_err_n": float(np.linalg.norm(ident.force_offset
                                                   - cfg.sensor.offset_force)),
        "torque_offset_err_nm": float(np.linalg.norm(ident.torque_offset
                                                     - cfg.sensor.offset_torque)),
        "noise_force_std_n": cfg.sensor.noise_force_std,
        "samples_per_pose": int(np.median([m.n_samples for m in meas + vmeas])),
        "passed": passed,
        "sim_time_s": backend.time,
        "wall_time_s": time.perf_counter() - wall0,
    }
    return fig, ident, cfg


# --------------------------------------------------------------------------- writing

_FMT = {"mass": ("{:.5f}", "[kg]"), "com_in_sensor": ("{:.6f}", "[m]"),
        "force_offset": ("{:.5f}", "[N]"), "torque_offset": ("{:.6f}", "[N·m]")}


def _yaml_value(key: str, value) -> str:
    fmt = _FMT[key][0]
    if np.ndim(value) == 0:
        return fmt.format(float(value))
    return "[" + ", ".join(fmt.format(float(x)) for x in value) + "]"


def update_tool_block(text: str, values: dict, comment: str = "identified") -> str:
    """``text`` (a robot config.yaml) with the given keys of its block-style ``tool:``
    mapping set to ``values`` (key → number or 3-vector); keys not present are added at
    the end of the block. Every other line is kept verbatim.

    Raises ValueError when there is no block-style top-level ``tool:`` mapping.
    """
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines)
                  if re.match(r"^tool:\s*(#.*)?$", ln.rstrip("\r\n"))), None)
    if start is None:
        raise ValueError("no block-style top-level 'tool:' mapping in the file")
    end = start + 1          # one past the last indented line of the block
    for i in range(start + 1, len(lines)):
        s = lines[i].rstrip("\r\n")
        if not s.strip():
            continue
        if not s[0].isspace():
            break
        end = i + 1
    block = lines[start + 1:end]
    first_key = next((ln for ln in block if re.match(r"^\s+[A-Za-z_]\w*:", ln)), None)
    if first_key is None:
        raise ValueError("the 'tool:' block has no keys")
    indent = re.match(r"^(\s+)", first_key).group(1)
    nl = "\r\n" if lines[start].endswith("\r\n") else "\n"
    new_block: list[str] = []
    seen: set[str] = set()
    i = 0
    while i < len(block):
        ln = block[i]
        i += 1
        m = re.match(rf"^{re.escape(indent)}([A-Za-z_]\w*):(.*)$", ln.rstrip("\r\n"))
        if not m or m.group(1) not in values:
            new_block.append(ln if ln.endswith(("\n", "\r")) else ln + nl)
            continue
        key, rest = m.group(1), m.group(2)
        c = re.search(r"(^|\s)#\s?(.*)$", rest)
        old_comment = c.group(2).strip() if c else ""
        value_text = rest[:c.start()] if c else rest
        if not value_text.strip():      # block sequence on the following deeper lines
            while (i < len(block) and block[i].strip()
                   and len(block[i]) - len(block[i].lstrip()) > len(indent)):
                i += 1
        unit = _FMT[key][1]
        note = f"{unit} {comment}"
        if old_comment and old_comment != unit and not old_comment.startswith(
                unit + " identified"):
            note += f"; was: {old_comment}"
        new_block.append(f"{indent}{key}: {_yaml_value(key, values[key])}   # {note}{nl}")
        seen.add(key)
    for key, value in values.items():
        if key not in seen:
            new_block.append(f"{indent}{key}: {_yaml_value(key, value)}   "
                             f"# {_FMT[key][1]} {comment}{nl}")
    out = lines[:start + 1] + new_block + lines[end:]
    return "".join(out)


def write_tool_section(config_path: Path | str, ident, comment: str | None = None) -> Path:
    """Store the identified tool in ``config_path`` atomically (targeted edit of its
    ``tool:`` block; temp file in the same folder, checked by loading it, fsync,
    ``os.replace``). Returns the path written."""
    path = Path(config_path)
    comment = comment or f"identified by qp-cobot identify-tool {time.strftime('%Y-%m-%d')}"
    values = {"mass": ident.mass, "com_in_sensor": ident.com_in_sensor,
              "force_offset": ident.force_offset, "torque_offset": ident.torque_offset}
    new_text = update_tool_block(path.read_text(), values, comment)

    def check(tmp: Path) -> None:           # the edited file must load and hold the values
        loaded = load_robot_config(tmp)
        for key, want, tol in (("mass", ident.mass, 1e-4),
                               ("com_in_sensor", ident.com_in_sensor, 1e-5),
                               ("force_offset", ident.force_offset, 1e-4),
                               ("torque_offset", ident.torque_offset, 1e-5)):
            got = getattr(loaded.tool, key)
            if not np.allclose(got, want, atol=tol):
                raise ConfigError(tmp, f"tool.{key}", f"edit did not take: {got} != {want}")

    atomic_write_text(path, new_text, check=check)
    return path


# --------------------------------------------------------------------------- CLI


def cmd_identify_tool(args) -> int:
    from ..identification import IdentificationError

    try:
        fig, ident, cfg = run_identification(
            args.robot, n_poses=args.poses, n_validate=args.validate, seed=args.seed,
            mass_scale=args.sim_mass_scale, com_shift=args.sim_com_shift,
            as_config=args.sim_tool_as_config, average_s=args.average_s,
            cond_max=args.cond_max)
    except IdentificationError as exc:
        _progress(f"qp-cobot identify-tool: refused: {exc}")
        if args.json:
            print(json.dumps({"robot": args.robot, "error": str(exc), "kind": exc.kind,
                              "advice": exc.advice, "passed": False}))
        return 2
    except RuntimeError as exc:
        _progress(f"qp-cobot identify-tool: failed: {exc}")
        if args.json:
            print(json.dumps({"robot": args.robot, "error": str(exc), "passed": False}))
        return 1
    _progress(f"  compensated residual over {fig['validation_poses']} poses: max "
              f"{fig['identify_residual_n']:.3f} N (limit {RESIDUAL_N_MAX}), "
              f"{fig['identify_residual_nm']:.4f} N·m (limit {RESIDUAL_NM_MAX}); with the "
              f"configured tool it would be {fig['config_tool_residual_n']:.3f} N, "
              f"{fig['config_tool_residual_nm']:.4f} N·m")
    _progress(f"  mass error {fig['mass_err_kg'] * 1e3:+.2f} g, centre of mass error "
              f"{fig['com_err_mm']:.2f} mm ({fig['wall_time_s']:.1f} s wall, "
              f"{fig['sim_time_s']:.1f} s simulated)")
    fig["written"] = None
    if args.write:
        path = write_tool_section(cfg.path, ident)
        fig["written"] = str(path)
        _progress(f"  tool section written to {path}")
    else:
        _progress("  (not written: pass --write to store the tool in the robot's config)")
    if args.json:
        print(json.dumps(fig))
    return 0 if fig["passed"] else 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify-tool",
        help="identify the tool's mass, centre of mass and F/T offsets (simulation)",
        description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="ur5", help="robot name or path to its config.yaml")
    p.add_argument("--poses", type=int, default=10, help="identification poses (>= 4)")
    p.add_argument("--validate", type=int, default=20, help="random validation poses")
    p.add_argument("--seed", type=int, default=0, help="pose-set and sensor-noise seed")
    p.add_argument("--average-s", type=float, default=0.5,
                   help="[s] F/T averaging window per pose")
    p.add_argument("--cond-max", type=float, default=None,
                   help="refuse pose sets above this scaled condition number")
    p.add_argument("--sim-mass-scale", type=float, default=1.3,
                   help="simulated tool mass / configured mass")
    p.add_argument("--sim-com-shift", type=float, nargs=3, default=list(DEFAULT_COM_SHIFT),
                   metavar=("DX", "DY", "DZ"),
                   help="[m] simulated tool com minus the configured one (sensor frame)")
    p.add_argument("--sim-tool-as-config", action="store_true",
                   help="simulate exactly the configured tool")
    p.add_argument("--write", action="store_true",
                   help="write the identified tool into the robot's config.yaml")
    p.add_argument("--json", action="store_true", help="print the figures as JSON (last line)")
    p.set_defaults(func=cmd_identify_tool)
