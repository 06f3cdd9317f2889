"""The ``tdcr`` command line: thin wrappers over the experiments' ``run`` functions.

Exit status: 0 done; 2 bad input (``tdcr <verb>: error: ...``, nothing done, or a file or path
that cannot be used); 3 the physics diverged (what was recorded is kept); 4 a damaged recording
(what survived its checks was used, and the damage is named); 5 the robot faulted or a servo is
missing (the servos were commanded to zero with torque off; what was recorded is kept); 130
interrupted (Ctrl-C: the servos stopped, what was recorded is finished and kept).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from tdcr.experiments.arguments import (arg_input_file, arg_int, arg_output_dir, arg_output_file, arg_real,
                                        arg_seconds, arg_seed)
from tdcr.plants.config_io import ConfigError

EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_DAMAGED, EXIT_FAULT, EXIT_INTERRUPTED = 2, 3, 4, 5, 130


def _robot(args: argparse.Namespace):
    from tdcr.plants.robot import RobotConfig

    config = RobotConfig.from_toml(args.robot) if getattr(args, "robot", None) else RobotConfig()
    if getattr(args, "modules", None) is not None:
        config = config.with_modules(args.modules)
    return config


def _cmd_simulate(args: argparse.Namespace) -> int:
    from tdcr.experiments.simulate import run

    summary = run(scenario=args.scenario, seconds=args.seconds, seed=args.seed, out=args.out,
                  config=_robot(args), robot_seed=args.robot_seed, progress=not args.json and sys.stderr.isatty() or args.progress,
                  plot=not args.no_plot)
    _print_summary(summary, args.json)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from tdcr.experiments.replay import run

    summary = run(recording=args.recording, observer=args.observer, joint_model=args.joint_model,
                  calibration=args.calibration, window_s=args.window_s, score_from_s=args.score_from_s,
                  same_power_up=args.same_power_up, headings=args.headings, mocap=args.mocap, markers=args.markers,
                  mocap_start_s=args.mocap_start_s)
    _print_summary(summary, args.json)
    for warning in summary["warnings"]:
        print(f"tdcr replay: warning: {warning}", file=sys.stderr)
    if summary["corrupt"]:
        print(f"tdcr replay: error: {args.recording} is corrupt ({'; '.join(summary['damage'])}); "
              f"the figures above cover the {summary['records_read']} records that passed their checks", file=sys.stderr)
        return EXIT_DAMAGED
    if summary["truncated"]:
        print(f"tdcr replay: warning: {args.recording} is truncated ({'; '.join(summary['damage'])}): "
              "a killed run, read up to its last complete chunk", file=sys.stderr)
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from tdcr.experiments.calibrate import run

    summary = run(iron=args.iron, window=args.window, joint_model=args.joint_model, out=args.out,
                  config=_robot(args) if args.robot else None, headings=args.headings, field_uT=args.field_uT,
                  strict=not args.lenient, loaded=args.loaded)
    summary.pop("_calibration")
    if args.json:
        print(json.dumps(_finite(summary), allow_nan=False))
    else:
        q = summary.pop("quality")
        print("iron session (per board): readings used / turning, sphere coverage, RMS residual")
        for b in q["iron"]:
            print(f"  board {b['board']}: {b['used']} / {b['readings']}, {b['coverage_pct']:.0f} %, {b['rms_uT']:.2f} uT")
        c = q["capture"]
        print(f"q^0 capture: {c['frames']} frames, max rate {c['max_rate_rad_s']:.3f} rad/s, "
              f"spread {c['max_spread_deg']:.2f} deg, max tilt {c['max_tilt_deg']:.1f} deg (board {c['tilted_board']})")
        print(f"alignment (per joint, headings {q['headings']}): pulses, RMS angle, parameter std, fix std, heading origin")
        for j in q["window"]:
            print(f"  joint {j['joint']}: {j['pulses']}, {j['rms_deg']:.2f} deg, {j['param_std_deg']:.2f} deg, "
                  f"{j['fix_std_deg']:.2f} deg, {j['heading_origin_deg']:+.2f} deg")
        if "loaded" in q:
            a = q["loaded"]
            print(f"loaded session: {a['pulses']} pulses over {a['tension_span_N']:.1f} N of summed tension, "
                  f"k_axial per joint {a['per_joint_N_per_m']} N/m")
        _print_summary({k: v for k, v in summary.items() if k != "warnings"}, False)
    for warning in summary["warnings"]:
        print(f"tdcr calibrate: warning: {warning}", file=sys.stderr)
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from tdcr.experiments.identify import run

    summary = run(out=args.out, plant=args.plant, recording=args.recording, tendon=args.tendon, robot=args.robot_id,
                  n_modules=args.modules, seed=args.seed, joint_model=args.joint_model, calibration=args.calibration,
                  record=args.record, plot=not args.no_plot)
    summary.pop("_model"), summary.pop("_truth_model")
    _print_summary(summary, args.json)
    for warning in summary["warnings"]:
        print(f"tdcr identify: warning: {warning}", file=sys.stderr)
    return 0


def _hardware(args: argparse.Namespace) -> dict:
    """The ports and protocol given on the command line (None: the robot TOML's [hardware] table)."""
    keys = ("servo_port", "sensor_port", "sensor_protocol", "servo_baud", "sensor_baud")
    return {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}


def _say(verb: str):
    return lambda text: print(f"tdcr {verb}: {text}", file=sys.stderr, flush=True)


def _cmd_height_hold(args: argparse.Namespace) -> int:
    from tdcr.experiments.height_hold import run

    hardware = args.plant == "hardware"
    extra = {}
    if hardware:
        extra = {"config": _robot(args) if args.robot or args.modules else None, "hardware": _hardware(args),
                 "joint_model": args.joint_model, "calibration": args.calibration, "on_event": _say("height-hold")}
    else:
        given = [k for k in ("servo_port", "sensor_port", "sensor_protocol", "servo_baud", "sensor_baud", "joint_model",
                             "calibration", "robot") if getattr(args, k) is not None]
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise ValueError(f"height hold: {flags}: expected only with --plant hardware (the simulated robot has its "
                             "own files and no ports), got them with --plant sim")
    if hardware and args.joint_model is not None:
        from tdcr.estimation.joint_model import load_joint_model

        extra["joint_model"] = load_joint_model(args.joint_model)
    summary = run(controller=args.controller, plant=args.plant, seconds=args.seconds, target_m=1e-3 * args.target_mm,
                  seed=args.seed, tendon=args.tendon, out=args.out, progress=not args.json and sys.stderr.isatty(),
                  model=args.model, n_modules=args.modules or 8, **extra)
    fault = summary["terminated"] and str(summary["terminated_because"]).startswith("plant fault")
    if fault:
        print(f"tdcr height-hold: error: the robot faulted ({summary['terminated_because']}); the recording so "
              "far is kept", file=sys.stderr)
    if args.json:
        print(json.dumps(_finite(summary), allow_nan=False))
        return EXIT_FAULT if fault else 0
    for side in ("estimated", "true", "mocap"):
        if summary.get(side) is not None:
            print(f"{'motion-capture (simulated reference)' if side == 'mocap' else side} height:")
            _print_summary(summary[side], False)
    rest = {k: v for k, v in summary.items() if k not in ("estimated", "true", "mocap")}
    _print_summary(rest, False)
    return EXIT_FAULT if fault else 0


def _cmd_servos(args: argparse.Namespace) -> int:
    from tdcr.experiments.servos import scan

    report = scan(config=_robot(args), port=args.servo_port, baud=args.baud, ids=tuple(args.ids) if args.ids else None)
    if args.json:
        print(json.dumps(_finite(report), allow_nan=False))
    else:
        print(f"{report['port']} at {report['baud']} baud")
        for s in report["servos"]:
            if not s["found"]:
                print(f"  ID {s['id']:3d} (tendon {s['tendon']}): MISSING (no answer)")
                continue
            print(f"  ID {s['id']:3d} (tendon {s['tendon']}): model {s['model_number']}, firmware {s['firmware_version']}, "
                  f"mode {s['operating_mode']} ({s['operating_mode_name']}), torque {'on' if s['torque_enable'] else 'off'}, "
                  f"velocity limit {s['velocity_limit_rad_s']:.3f} rad/s, current limit {s['current_limit_A']:.3f} A, "
                  f"error 0x{s['hardware_error_status']:02x}{' (' + s['hardware_error'] + ')' if s['hardware_error'] else ''}, "
                  f"position {s['present_position_rad']:.3f} rad, {s['present_temperature_C']:.0f} degC, "
                  f"{s['present_input_voltage_V']:.1f} V")
    if not report["ok"]:
        if report.get("answers_at_baud"):
            print(f"tdcr servos: the servos answer at {report['answers_at_baud']} baud: give --baud "
                  f"{report['answers_at_baud']}", file=sys.stderr)
        what = [f"missing: {report['missing']}" if report["missing"] else "",
                f"not an XM540-W270: {report['wrong_model']}" if report["wrong_model"] else "",
                f"faulted: {report['faulted']}" if report["faulted"] else ""]
        print(f"tdcr servos: error: expected every servo present and without a hardware error, got "
              f"{'; '.join(w for w in what if w)}", file=sys.stderr)
        return EXIT_FAULT
    return 0


def _cmd_jog(args: argparse.Namespace) -> int:
    from tdcr.experiments.servos import jog

    live = sys.stderr.isatty()
    config = _robot(args)

    def show(state) -> None:
        if live:
            print(f"\r  tendon {args.tendon}: {state.position_rad[args.tendon]:+8.3f} rad, "
                  f"{state.current_A[args.tendon]:+.3f} A", end="", file=sys.stderr, flush=True)

    try:
        summary = jog(config=config, port=args.servo_port, baud=args.baud, tendon=args.tendon,
                      velocity_rad_s=args.velocity, seconds=args.seconds, on_state=show)
    finally:
        if live:
            print(file=sys.stderr)
    _print_summary(summary, args.json)
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from tdcr.experiments.record_robot import run

    live = sys.stderr.isatty() and not args.json
    summary = run(config=_robot(args), seconds=args.seconds, out=args.out, torque=args.torque == "on",
                  hardware=_hardware(args), on_event=_say("record"),
                  on_status=(lambda line: print("\r" + line, end="", file=sys.stderr, flush=True)) if live else None)
    if live:
        print(file=sys.stderr)
    _print_summary(summary, args.json)
    return 0


def _cmd_emulate(args: argparse.Namespace) -> int:
    from tdcr.experiments.emulate import run

    def ready(info: dict) -> None:
        if args.json:
            print(json.dumps(info), flush=True)
            return
        print(f"servo port:  {info['servo_port']}")
        print(f"sensor port: {info['sensor_port']} ({info['sensor_protocol']})")
        files = (f" --joint-model {info['joint_model']} --calibration {info['calibration']}"
                 if "joint_model" in info else " --joint-model J --calibration C")
        print(f"try: tdcr height-hold --plant hardware --servo-port {info['servo_port']} --sensor-port "
              f"{info['sensor_port']}" + (f" --sensor-protocol {info['sensor_protocol']}"
                                          if info["sensor_protocol"] != "tdcr-bus" else "")
              + f"{files} --modules {info['n_modules']} --seed {info['seed']}", flush=True)

    summary = run(config=_robot(args) if args.robot or args.modules else None, seed=args.seed,
                  robot=args.robot_id, speed=args.speed, sensor_protocol=args.sensor_protocol, seconds=args.seconds,
                  load_at_s=None if args.no_load else args.load_at_s, files_out=args.files_out,
                  truth_out=args.truth_out, on_ready=ready)
    if not args.json:
        _print_summary(summary, False)
    return 0


def _cmd_import_log(args: argparse.Namespace) -> int:
    from tdcr.experiments.import_log import run

    summary = run(log=args.log, fmt=args.format, out=args.out, n_modules=args.modules)
    _print_summary(summary, args.json)
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from tdcr.experiments.analyze import run

    result = run(n_modules=args.modules, out_dir=args.out)
    if args.json:
        print(json.dumps(_finite(result), allow_nan=False))
        return 0
    for row in result["operating_points"]:
        print(f"{row['operating_point']}:")
        _print_summary({k: v for k, v in row.items() if k != "operating_point"}, False)
    print("written:", ", ".join(result.get("outputs", [])))
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from tdcr.ctrl.tuning import tune
    from tdcr.experiments.sim_robot import height_hold_env, height_map_of, true_tip_height

    summary = tune(study=args.study, storage=args.storage, trials=args.trials, robots=args.robots,
                   controller=args.controller, seed=args.seed, out_dir=args.out, heartbeat_s=args.heartbeat_s, seconds=args.seconds,
                   progress=not args.json and sys.stderr.isatty(), make_env=height_hold_env, height_map_of=height_map_of,
                   scored_height=true_tip_height)
    _print_summary(summary, args.json)
    return 0


def _cmd_train_joint_model(args: argparse.Namespace) -> int:
    from tdcr.experiments.train_joint_model import run

    summary = run(out=args.out, poses=args.poses, sessions=args.sessions, holdout=args.holdout, epochs=args.epochs,
                  seed=args.seed, csv=args.csv, config=_robot(args), progress=not args.json and sys.stderr.isatty())
    _print_summary(summary, args.json)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from tdcr.experiments.evaluate import drift_table, markdown_table, run

    result = run(trials=args.trials, seed=args.seed, seconds=args.seconds, init_s=args.init_seconds, poses=args.poses,
                 cyclic_s=args.cyclic_seconds, hold_s=args.hold_seconds,
                 out_dir=args.out, config=_robot(args), progress=not args.json and sys.stderr.isatty())
    if args.json:
        print(json.dumps(_finite(result), allow_nan=False))
    else:
        print("Backbone RMSE (mm)\n" + markdown_table(result, "backbone_rmse_mm"))
        print("Tip RMSE (mm)\n" + markdown_table(result, "tip_rmse_mm"))
        print("Drift (mm / 50 s)\n" + drift_table(result))
        print("written:", ", ".join(result.get("outputs", [])))
    return 0


def _finite(value):
    """The summary with NaN and inf as null (strict JSON has no NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(_finite(summary), allow_nan=False))
        return
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"{k:<{width}}  {v}")


def _cmd_bench(args: argparse.Namespace) -> int:
    from tdcr.benchmarks import run_benchmarks

    results = run_benchmarks(args.names, quick=args.quick)
    for r in results:
        print(f"{r['name']:<32} {r['value']:>14.6g} {r['unit']}")
    if args.json:
        print(json.dumps(results))
    return 0


def _hardware_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--servo-port", help="the servos' serial port (default: the robot TOML's [hardware])")
    parser.add_argument("--sensor-port", help="the sensing boards' serial port")
    parser.add_argument("--sensor-protocol", choices=("tdcr-bus", "modtenv1"),
                        help="tdcr-bus (docs/sensor-bus.md) or modtenv1 (the predecessor's text rows)")
    parser.add_argument("--servo-baud", type=arg_int(9600, 4_500_000))
    parser.add_argument("--sensor-baud", type=arg_int(9600, 12_000_000))


def build_parser() -> argparse.ArgumentParser:
    from tdcr.estimation.observers import VARIANTS
    from tdcr.plants.sim.scenarios import ALL_NAMES

    p = argparse.ArgumentParser(prog="tdcr", description="Closed-loop control of a magnetic-inertial sensing TDCR.")
    sub = p.add_subparsers(dest="verb", required=True)
    seed, modules = arg_seed(), arg_int(1, 64)
    robot = arg_input_file("a RobotConfig TOML file")

    s = sub.add_parser("simulate", help="run a scenario on the simulated robot; write a recording and a plot")
    s.add_argument("--scenario", choices=ALL_NAMES, default="3d-curl",
                   help="a trial, a drift recording, or a calibration session (iron-session: 90 s; init-window: 46 s; "
                        "loaded-session: 48 s)")
    s.add_argument("--seconds", type=arg_seconds(), default=20.0)
    s.add_argument("--seed", type=seed, default=0)
    s.add_argument("--robot-seed", type=seed, help="which simulated robot (its manufacturing spread; default: from "
                                                    "--seed): record a robot's sessions and trials with one")
    s.add_argument("--out", type=arg_output_file(".mcap"), default="runs/run.mcap",
                   help="recording path (.mcap); the plot goes beside it (.png)")
    s.add_argument("--robot", type=robot, help="RobotConfig TOML file (defaults: the paper's robot)")
    s.add_argument("--modules", type=modules, help="override the number of sensing modules N")
    s.add_argument("--no-plot", action="store_true")
    s.add_argument("--progress", action="store_true", help="show progress even when not on a terminal")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("replay", help="replay a recording through an observer; score it when it has ground truth")
    r.add_argument("recording", type=arg_input_file("an MCAP recording"))
    r.add_argument("--observer", default="quaternion", choices=VARIANTS)
    r.add_argument("--joint-model", type=arg_input_file("a joint model artifact (.npz)"),
                   help="joint model artifact (.npz) for the fused observer")
    r.add_argument("--calibration", type=arg_input_file("a calibration file (.npz)"),
                   help="saved robot calibration (.npz, docs/calibration.md): W_i and A_i")
    r.add_argument("--window-s", type=arg_seconds(allow_zero=True), default=45.0,
                   help="the initialization window after the q^0 capture (fused, magnetic; the paper: 45 s)")
    r.add_argument("--score-from-s", type=arg_seconds(allow_zero=True),
                   help="score from this long after the first frame (default: the window's end for fused and "
                        "magnetic, else the start)")
    r.add_argument("--headings", default="auto", choices=("auto", "shared", "fit", "earth"),
                   help="the window's heading origins (fused, magnetic): one shared, one per board (fitted, or read "
                        "off the Earth field), or whichever "
                        "explains the window; --window-s 0 --headings shared with a calibration is the env's observer")
    r.add_argument("--same-power-up", action="store_true",
                   help="the recording was made in the power-up of --calibration's window: use its q^0 and "
                        "heading origins, fuse from the first frame")
    r.add_argument("--mocap", type=arg_input_file("a Motive CSV export"),
                   help="score against this OptiTrack Motive CSV take instead of the recording's truth (docs/mocap.md)")
    r.add_argument("--markers", type=arg_input_file("a marker map (.toml)"),
                   help="the take's marker-to-segment map (TOML, docs/mocap.md)")
    r.add_argument("--mocap-start-s", type=arg_real(-1e7, 1e7, unit="s"), default=0.0,
                   help="the recording's time at the take's first frame (from your sync); the scoring fits the "
                        "rest within +-0.1 s")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.set_defaults(func=_cmd_replay)

    t = sub.add_parser("train-joint-model", help="train the magnetic joint model on the simulated rig or a CSV")
    t.add_argument("--out", type=arg_output_file(), default="models/joint_model.npz",
                   help="the artifact, written at exactly this path (.npz by convention)")
    t.add_argument("--poses", type=arg_int(100, 10_000_000), default=15000)
    t.add_argument("--sessions", type=arg_int(2, 1000), default=5)
    t.add_argument("--holdout", type=arg_int(1, 999), default=1, help="whole sessions held out for evaluation (the last ones)")
    t.add_argument("--epochs", type=arg_int(1, 100_000), default=200)
    t.add_argument("--seed", type=seed, default=0)
    t.add_argument("--csv", type=arg_input_file("a rig CSV file"), help="train on real rig data instead (docs/joint-model.md)")
    t.add_argument("--robot", type=robot, help="RobotConfig TOML file (geometry and sensors of the simulated rig)")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_cmd_train_joint_model)

    e = sub.add_parser("evaluate", help="the paper's Table I in simulation: scenarios x trials x observer variants")
    e.add_argument("--trials", type=arg_int(1, 1000), default=5)
    e.add_argument("--seed", type=seed, default=0)
    e.add_argument("--seconds", type=arg_seconds(), default=20.0, help="scored length of each trial")
    e.add_argument("--init-seconds", type=arg_seconds(lo=1.0), default=45.0, help="initialization window before each trial")
    e.add_argument("--poses", type=arg_int(100, 10_000_000), default=6000, help="training-rig poses for the joint model")
    e.add_argument("--cyclic-seconds", type=arg_seconds(allow_zero=True), default=500.0,
                   help="cyclic drift recording (the paper: 500 s; 0 skips)")
    e.add_argument("--hold-seconds", type=arg_seconds(allow_zero=True), default=300.0,
                   help="static hold drift recording (the paper: 1800 s; 0 skips)")
    e.add_argument("--out", type=arg_output_dir(), default="runs/evaluate", help="folder for table.json and table.md")
    e.add_argument("--robot", type=robot, help="RobotConfig TOML file")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=_cmd_evaluate)

    c = sub.add_parser("calibrate", help="a robot's calibration (W_i, A_i, q^0, heading origins, noise densities) "
                                         "from an iron-session and an initialization-window recording")
    c.add_argument("--iron", required=True, type=arg_input_file("an iron-session recording (.mcap)"),
                   help="each board turned by hand through many attitudes, coils off (tdcr simulate --scenario iron-session)")
    c.add_argument("--window", required=True, type=arg_input_file("an initialization-window recording (.mcap)"),
                   help="hanging still and straight, then bends in many directions with the coils pulsing "
                        "(tdcr simulate --scenario init-window)")
    c.add_argument("--loaded", type=arg_input_file("a loaded-session recording (.mcap)"),
                   help="every tendon wound together in steps, coils pulsing: the joints' axial stiffness "
                        "(tdcr simulate --scenario loaded-session)")
    c.add_argument("--joint-model", required=True, type=arg_input_file("a joint model artifact (.npz)"))
    c.add_argument("--out", type=arg_output_file(), default="calibration.npz", help="the calibration (.npz)")
    c.add_argument("--robot", type=robot, help="RobotConfig TOML file (default: the window recording's)")
    c.add_argument("--headings", default="auto", choices=("auto", "shared", "fit", "earth"),
                   help="the boards' heading origins: one for all, one per board (fitted with their drift, or read "
                        "off the Earth field by each board's magnetometer), or whichever explains the window")
    c.add_argument("--field-uT", type=arg_real(1.0, 200.0, unit="uT"), help="the site's Earth field (default: the robot's)")
    c.add_argument("--lenient", action="store_true", help="warn instead of refusing a poor window")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_cmd_calibrate)

    i = sub.add_parser("identify", help="the MPC's reduced models (height map, lag, dead time, bend map) from an "
                                        "excitation run on a plant or read from its recording")
    i.add_argument("--plant", default="sim", choices=("sim", "hardware"), help="run the excitation on this plant")
    i.add_argument("--recording", type=arg_input_file("an MCAP recording of the excitation"),
                   help="identify from this recording instead (needs --joint-model and --calibration)")
    i.add_argument("--tendon", type=arg_int(0, 3), default=0)
    i.add_argument("--robot-id", type=seed, default=0, help="which simulated robot")
    i.add_argument("--modules", type=modules, default=8)
    i.add_argument("--seed", type=seed, default=0)
    i.add_argument("--joint-model", type=arg_input_file("a joint model artifact (.npz)"))
    i.add_argument("--calibration", type=arg_input_file("a calibration file (.npz)"))
    i.add_argument("--record", type=arg_output_file(".mcap"), help="record the excitation here (.mcap)")
    i.add_argument("--out", type=arg_output_file(), default="model.npz", help="the identified model (.npz); "
                                                                            "its figure goes beside it (.png)")
    i.add_argument("--no-plot", action="store_true")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=_cmd_identify)

    h = sub.add_parser("height-hold", help="the paper's closed-loop height hold: 40 mm, a 500 g load at 24 s")
    h.add_argument("--controller", default="pid", choices=("pid", "mpc"))
    h.add_argument("--plant", default="sim", choices=("sim", "hardware"))
    h.add_argument("--model", type=arg_input_file("an identified model (.npz)"),
                   help="the MPC's model (tdcr identify); default: the simulated robot's, identified from its estimate")
    h.add_argument("--seconds", type=arg_seconds(lo=40.0), default=40.0, help="control time (at least 40 s)")
    h.add_argument("--target-mm", type=arg_real(0.0, 200.0, lo_open=True, unit="mm"), default=40.0)
    h.add_argument("--tendon", type=arg_int(0, 3), default=0, help="the tendon chosen before the trial")
    h.add_argument("--seed", type=seed, default=0)
    h.add_argument("--out", type=arg_output_file(".mcap"), default="runs/height-hold.mcap",
                   help="recording; the figure goes beside it (.png)")
    h.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    h.add_argument("--modules", type=modules, help="sensing modules (default 8, the paper's height-hold robot)")
    h.add_argument("--robot", type=robot, help="the robot's TOML (its [hardware] table: ports, IDs, directions)")
    _hardware_arguments(h)
    h.add_argument("--joint-model", type=arg_input_file("a joint model (.npz or .onnx)"),
                   help="hardware: the robot's joint model (tdcr train-joint-model, or an ONNX export)")
    h.add_argument("--calibration", type=arg_input_file("a calibration (.npz)"),
                   help="hardware: the robot's calibration (tdcr calibrate)")
    h.set_defaults(func=_cmd_height_hold)

    v = sub.add_parser("servos", help="scan the tendon servos: model, firmware, mode, limits, errors, position, temperature")
    v.add_argument("--servo-port", required=True)
    v.add_argument("--baud", type=arg_int(9600, 4_500_000), help="default: the robot TOML's (57600)")
    v.add_argument("--ids", type=arg_int(0, 252), nargs="+", help="one ID per tendon, in tendon order (default 10 11 12 13)")
    v.add_argument("--robot", type=robot)
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=_cmd_servos)

    j = sub.add_parser("jog", help="turn one tendon's spool for a while (take up slack); Ctrl-C stops it safely")
    j.add_argument("--servo-port", required=True)
    j.add_argument("--baud", type=arg_int(9600, 4_500_000))
    j.add_argument("--tendon", type=arg_int(0, 3), required=True)
    j.add_argument("--velocity", type=arg_real(-10.0, 10.0, unit="rad/s"), required=True,
                   help="spool velocity, rad/s (positive winds the tendon in)")
    j.add_argument("--seconds", type=arg_real(0.0, 600.0, lo_open=True, unit="s"), required=True, help="at most 600 s")
    j.add_argument("--robot", type=robot)
    j.add_argument("--json", action="store_true")
    j.set_defaults(func=_cmd_jog)

    rec = sub.add_parser("record", help="the robot's raw streams to a recording, with a live line of rates and errors")
    rec.add_argument("--plant", default="hardware", choices=("hardware",))
    _hardware_arguments(rec)
    rec.add_argument("--seconds", type=arg_seconds(), required=True)
    rec.add_argument("--out", type=arg_output_file(".mcap"), required=True)
    rec.add_argument("--torque", default="off", choices=("off", "on"),
                     help="off (default): the spools turn freely, the robot is moved by hand; on: they hold")
    rec.add_argument("--robot", type=robot)
    rec.add_argument("--modules", type=modules)
    rec.add_argument("--json", action="store_true")
    rec.set_defaults(func=_cmd_record)

    em = sub.add_parser("emulate", help="the simulated robot behind both device emulators on ptys; prints the ports")
    em.add_argument("--modules", type=modules, help="sensing modules (default 8, the height-hold robot)")
    em.add_argument("--robot", type=robot)
    em.add_argument("--robot-id", type=seed, default=0, help="which simulated robot (its manufacturing spread)")
    em.add_argument("--seed", type=seed, default=0, help="the trial's noise: as tdcr height-hold --seed on the sim")
    em.add_argument("--speed", type=arg_real(0.1, 20.0, unit="x"), default=1.0, help="wall-clock speed-up")
    em.add_argument("--sensor-protocol", default="tdcr-bus", choices=("tdcr-bus", "modtenv1"))
    em.add_argument("--seconds", type=arg_seconds(), help="run this long (default: until Ctrl-C)")
    em.add_argument("--load-at-s", type=arg_seconds(), default=24.0,
                    help="hang the tip load this long after the first non-zero goal velocity (the protocol's 24 s)")
    em.add_argument("--no-load", action="store_true")
    em.add_argument("--files-out", type=arg_output_dir(), help="write the simulated robot's joint model and calibration here")
    em.add_argument("--truth-out", type=arg_output_file(".mcap"), help="record the simulated ground truth here")
    em.add_argument("--json", action="store_true", help="print the ports as one JSON line")
    em.set_defaults(func=_cmd_emulate)

    il = sub.add_parser("import-log", help="a saved log of another robot's stream into our recording format")
    il.add_argument("log", type=arg_input_file("a text log"))
    il.add_argument("--format", default="modtenv1", choices=("modtenv1",))
    il.add_argument("--out", type=arg_output_file(".mcap"), required=True)
    il.add_argument("--modules", type=modules, help="sensing modules (default: as many as the log shows)")
    il.add_argument("--json", action="store_true")
    il.set_defaults(func=_cmd_import_log)

    a = sub.add_parser("analyze", help="the PID height loop linearized at the hanging and curled operating points")
    a.add_argument("--modules", type=modules, default=8)
    a.add_argument("--out", type=arg_output_dir(), default="runs/analyze", help="folder for analysis.png")
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=_cmd_analyze)

    t = sub.add_parser("tune", help="optuna study of PID gains (or MPC weights) on simulated robots, height-hold cost")
    t.add_argument("--study", default="height-hold-pid")
    t.add_argument("--trials", type=arg_int(1, 100_000), default=20, help="trials this worker runs")
    t.add_argument("--robots", type=arg_int(1, 256), default=2, help="simulated robots per trial (one process each)")
    t.add_argument("--controller", default="pid", choices=("pid", "mpc"))
    t.add_argument("--storage", help="database URL shared by workers (postgresql://user@host/db); "
                                     "default: the SQLite file --out/STUDY.db")
    t.add_argument("--seed", type=seed, default=0)
    t.add_argument("--seconds", type=arg_seconds(lo=40.0), default=40.0, help="control time of each height hold")
    t.add_argument("--heartbeat-s", type=arg_int(1, 3600), default=10,
                   help="a running trial's heartbeat; one silent for 3 beats (a dead worker) is failed and retried")
    t.add_argument("--out", type=arg_output_dir(), default="runs/tune", help="folder of the local study file (NAME.db)")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=_cmd_tune)

    b = sub.add_parser("bench", help="run benchmarks (all, or those named)")
    b.add_argument("names", nargs="*")
    b.add_argument("--json", action="store_true", help="end with one JSON list of {name, value, unit}")
    b.add_argument("--quick", action="store_true", help="shorter runs (noisier figures)")
    b.set_defaults(func=_cmd_bench)
    return p


def _robot_faults() -> tuple[type, ...]:
    from tdcr.plants.hardware.dynamixel import ServoFault
    from tdcr.plants.hardware.plant import PlantFault
    from tdcr.plants.hardware.sensor_bus import SensorBusError

    return (ServoFault, PlantFault, SensorBusError)


def main(argv: list[str] | None = None) -> int:
    from tdcr.experiments.recording import RecordingDamaged

    parser = build_parser()
    args = parser.parse_args(argv)
    import warnings

    # a warning for a person at the bench (a slow latency timer, servos at another baud rate): one line, no source
    warnings.formatwarning = lambda message, category, *rest: f"tdcr {args.verb}: warning: {message}\n"
    try:
        return args.func(args)
    except KeyboardInterrupt as err:  # what was being recorded was finished on the way out
        notes = "; ".join(getattr(err, "__notes__", []))
        print(f"tdcr {args.verb}: interrupted" + (f"; {notes}" if notes else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    except RecordingDamaged as err:  # nothing in the file can be trusted
        print(f"tdcr {args.verb}: error: {err}", file=sys.stderr)
        return EXIT_DAMAGED
    except FloatingPointError as err:  # the physics diverged; what was recorded is kept and closed
        print(f"tdcr {args.verb}: error: {err}", file=sys.stderr)
        return EXIT_DIVERGED
    except _robot_faults() as err:  # the message says what the stop achieved (nothing driven: nothing to stop)
        notes = "; ".join(getattr(err, "__notes__", []))
        print(f"tdcr {args.verb}: error: {err}" + (f"; {notes}" if notes else ""), file=sys.stderr)
        return EXIT_FAULT
    except (ConfigError, ValueError, NotImplementedError) as err:
        print(f"tdcr {args.verb}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:  # a file that cannot be read or written (a full disk, a path that became a directory)
        where = f": {err.filename}" if getattr(err, "filename", None) else ""
        print(f"tdcr {args.verb}: error: {err.strerror or err}{where}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
