"""identify: fit the Ductopus model to test-bench logs (paper Sec. VI-A) and write a parameter file.

    identify BAG_OR_CSV [...] --out identified.yaml [--plots DIR] [--tests 1,2]
    identify --make-synthetic bench_bag [--csv]        # a synthetic bench session to try it on

Inputs (one or more, concatenated in time order of each file):

* a rosbag2 bag directory (MCAP) or a bare ``.mcap`` file with ``ductopus_interfaces/ActuatorCommand``
  on ``--command-topic`` (commanded rotor speeds, rad/s, and vane angles, vane units) and
  ``geometry_msgs/WrenchStamped`` from the F/T sensor on ``--wrench-topic`` (sensor frame);
* a CSV file (``.csv``) with a header line holding these columns (others ignored, ``#`` lines are
  comments), one row per F/T sample with the command in effect::

      t_s, rotor_speed_1_rad_s, rotor_speed_2_rad_s, vane_1, vane_2, vane_3, vane_4,
      force_x_n, force_y_n, force_z_n, torque_x_n_m, torque_y_n_m, torque_z_n_m

Outputs: the parameter file (``--out``, the form of config/ductopus.yaml: the prior file's values
with the identified ones replaced; it is loaded back with core.util.params.load_vehicle before the tool
reports success), fit plots (``--plots``: data vs model, residuals, outliers marked) and a JSON
report next to the parameter file. Exit status 0 on success, 2 when the log is refused (each
reason printed), 1 on a usage or I/O error.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import names
from ..core.offline import rig_data
from ..core.offline.identify import (
    BadLogError,
    IdentifyOptions,
    IdentifyResult,
    identify,
    parameter_file_text,
)
from ..core.offline.rig_data import RigConfig, RigLog
from ..core.util.params import ParameterError, default_config_dir, load_vehicle
from ..core.util.stamps import stamp_to_s

COMMAND_TOPIC = names.ACTUATORS       # ductopus_interfaces/ActuatorCommand
WRENCH_TOPIC = names.BENCH_WRENCH     # geometry_msgs/WrenchStamped of the F/T sensor


class InputError(RuntimeError):
    """An input file that cannot be read as a bench log."""


# --- reading --------------------------------------------------------------------------------------

def read_csv(path: Path) -> RigLog:
    with open(path, newline="") as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        return RigLog(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 4)), np.zeros(0),
                        np.zeros((0, 3)), np.zeros((0, 3)))
    reader = csv.reader(lines)
    header = [h.strip() for h in next(reader)]
    missing = [c for c in rig_data.CSV_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{path}: missing CSV columns {missing}; expected a header with "
                         f"{', '.join(rig_data.CSV_COLUMNS)}")
    col = [header.index(c) for c in rig_data.CSV_COLUMNS]
    rows = []
    for lineno, row in enumerate(reader, start=2):
        try:
            rows.append([float(row[i]) if row[i].strip() else float("nan") for i in col])
        except (ValueError, IndexError) as exc:
            raise InputError(f"{path}: data row {lineno}: {exc}; expected "
                             f"{len(rig_data.CSV_COLUMNS)} numeric columns") from exc
    a = np.array(rows, dtype=float).reshape(-1, len(rig_data.CSV_COLUMNS))
    t = a[:, 0]
    return RigLog(t.copy(), a[:, 1:3], a[:, 3:7], t.copy(), a[:, 7:10], a[:, 10:13])


def _mcap_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.mcap"), key=lambda p: (len(p.name), p.name))
        if not files:
            raise InputError(f"{path}: a directory without .mcap files is not a bag")
        return files
    return [path]


def _stamp_s(msg, log_time_ns: int, time_source: str) -> float:
    if time_source == "header":
        st = msg.header.stamp
        if st.sec or st.nanosec:
            return stamp_to_s(st)
    return log_time_ns * 1e-9


def read_bag(path: Path, command_topic: str, wrench_topic: str,
             time_source: str = "log") -> RigLog:
    """ActuatorCommand and WrenchStamped messages from a bag, decoded with mcap_ros2 (the schema
    in the file: no ROS install needed)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    cmd_t, cmd_w, cmd_d, ft_t, force, torque = [], [], [], [], [], []
    seen: dict[str, str] = {}
    for f in _mcap_files(path):
        try:
            with open(f, "rb") as fh:
                reader = make_reader(fh, decoder_factories=[DecoderFactory()])
                summary = reader.get_summary()
                if summary is not None:
                    for ch in summary.channels.values():
                        sc = summary.schemas.get(ch.schema_id)
                        seen[ch.topic] = sc.name if sc else "?"
                for _schema, channel, message, msg in reader.iter_decoded_messages(
                        topics=[command_topic, wrench_topic], log_time_order=True):
                    t = _stamp_s(msg, message.log_time, time_source)
                    if channel.topic == command_topic:
                        cmd_t.append(t)
                        cmd_w.append(list(msg.rotor_speed))
                        cmd_d.append(list(msg.vane_angle))
                    else:
                        w = msg.wrench
                        ft_t.append(t)
                        force.append([w.force.x, w.force.y, w.force.z])
                        torque.append([w.torque.x, w.torque.y, w.torque.z])
        except InputError:
            raise
        except Exception as exc:  # mcap raises several types for damaged files
            raise InputError(f"{f}: cannot read the bag ({type(exc).__name__}: {exc}); if the "
                             f"recorder was killed run `bag_recover {path}` first") from exc
    for topic, want in ((command_topic, "ActuatorCommand"), (wrench_topic, "WrenchStamped")):
        if topic in seen and not seen[topic].endswith(want):
            raise InputError(f"{path}: topic {topic} carries {seen[topic]}, expected {want}")
    if not cmd_t or not ft_t:
        have = ", ".join(f"{k} [{v}]" for k, v in sorted(seen.items())) or "none"
        print(f"[identify] {path}: {len(cmd_t)} messages on {command_topic}, {len(ft_t)} on "
              f"{wrench_topic}; topics in the bag: {have}", file=sys.stderr)

    def arr(x, width):
        return np.array(x, dtype=float).reshape(-1, width) if width else np.array(x, dtype=float)
    return RigLog(arr(cmd_t, 0), arr(cmd_w, 2), arr(cmd_d, 4), arr(ft_t, 0), arr(force, 3),
                    arr(torque, 3))


def read_log(path: Path, command_topic: str, wrench_topic: str, time_source: str) -> RigLog:
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    if path.is_file() and path.suffix.lower() == ".csv":
        return read_csv(path)
    return read_bag(path, command_topic, wrench_topic, time_source)


def concatenate(logs: Sequence[RigLog]) -> RigLog:
    """Several sessions into one; each later log is shifted to start after the previous one so
    that the settle windows and the zero-order hold never bridge two files."""
    if len(logs) == 1:
        return logs[0]
    parts: list[RigLog] = []
    offset = 0.0
    for lg in logs:
        lg = lg.copy()
        times = np.concatenate([lg.cmd_t_s, lg.ft_t_s])
        if times.size:
            shift = offset - float(np.nanmin(times))
            lg.cmd_t_s += shift
            lg.ft_t_s += shift
            offset = float(np.nanmax(np.concatenate([lg.cmd_t_s, lg.ft_t_s]))) + 10.0
        parts.append(lg)
    return RigLog(*(np.concatenate([getattr(p, n) for p in parts]) for n in (
        "cmd_t_s", "cmd_rotor_speed", "cmd_vane", "ft_t_s", "force_n", "torque_n_m")))


def rescale(log: RigLog, speed: float, vane: float, force: float, torque: float) -> RigLog:
    return RigLog(log.cmd_t_s, log.cmd_rotor_speed * speed, log.cmd_vane * vane, log.ft_t_s,
                    log.force_n * force, log.torque_n_m * torque)


# --- plots ----------------------------------------------------------------------------------------

def write_plots(result: IdentifyResult, out_dir: Path) -> list[Path]:
    """Data vs model and residual figures (matplotlib, Agg backend)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    t1 = result.test1
    if t1 is not None:
        fig, axs = plt.subplots(2, len(t1.axes), figsize=(6 * len(t1.axes), 7), squeeze=False)
        c = t1.c_m_delta.value
        for j, a in enumerate(t1.axes):
            fa = t1.per_axis[a]
            x, y, ok = t1.deflection[a], t1.torque[a], fa.inlier
            ax = axs[0][j]
            ax.plot(x[ok], y[ok], ".", ms=2, alpha=0.4, label="measured")
            if np.any(~ok):
                ax.plot(x[~ok], y[~ok], "rx", ms=4, label="outliers (not fitted)")
            xs = np.linspace(x.min(), x.max(), 50)
            ax.plot(xs, c * xs + fa.coef[1], "k-",
                    label=f"model C_Mdelta = {c:.5g} +- {t1.c_m_delta.ci:.2g}")
            ax.set_xlabel(f"ddelta_{'x' if a == 'roll' else 'y'} x airspeed factor [vane units]")
            ax.set_ylabel(f"body torque {'x' if a == 'roll' else 'y'} [N m]")
            ax.set_title(f"Test 1 ({a}): vane torque vs deflection")
            ax.grid(True)
            ax.legend(fontsize=8)
            r = y - (c * x + fa.coef[1])
            axs[1][j].plot(x[ok], r[ok], ".", ms=2, alpha=0.4)
            axs[1][j].axhline(0.0, color="k")
            axs[1][j].set_xlabel("deflection [vane units]")
            axs[1][j].set_ylabel("residual [N m]")
            axs[1][j].set_title(f"rms {np.sqrt(np.mean(r[ok] ** 2)):.3g} N m; max torque "
                                f"{t1.max_torque.value:.3f} N m")
            axs[1][j].grid(True)
        fig.tight_layout()
        p = out_dir / "test1_vane_torque.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    t2 = result.test2
    if t2 is not None:
        fig, axs = plt.subplots(3, 2, figsize=(12, 10))
        for row, (fit, label, unit, coef_names) in enumerate((
                (t2.thrust, "thrust", "N", ("C_Tz1", "C_Tz2")),
                (t2.torque, "yaw torque", "N m", ("C_Mz1", "C_Mz2")))):
            ok = fit.inlier
            for k in (0, 1):
                ax = axs[row][k]
                other = 1 - k
                partial = fit.y - fit.X[:, other] * fit.coef[other] - fit.coef[2]
                x = fit.X[:, k]
                ax.plot(x[ok], partial[ok], ".", ms=2, alpha=0.4, label="measured (partial)")
                if np.any(~ok):
                    ax.plot(x[~ok], partial[~ok], "rx", ms=4, label="outliers (not fitted)")
                xs = np.linspace(0.0, x.max(), 50)
                ax.plot(xs, fit.coef[k] * xs, "k-",
                        label=f"{coef_names[k]} = {fit.coef[k]:.5g} +- {fit.ci[k]:.2g}")
                ax.set_xlabel(f"W{k + 1}^2 [(rad/s)^2]")
                ax.set_ylabel(f"{label} - other rotor - bias [{unit}]")
                ax.set_title(f"Test 2: {label} vs rotor {k + 1} speed squared")
                ax.grid(True)
                ax.legend(fontsize=8)
            ax = axs[2][row]
            res = fit.residuals
            ax.plot(fit.predict()[ok], res[ok], ".", ms=2, alpha=0.4)
            ax.axhline(0.0, color="k")
            ax.set_xlabel(f"model {label} [{unit}]")
            ax.set_ylabel(f"residual [{unit}]")
            ax.set_title(f"{label}: rms {fit.residual_rms:.3g} {unit}, R^2 {fit.r2:.5f}")
            ax.grid(True)
        fig.tight_layout()
        p = out_dir / "test2_rotors.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written


# --- report ---------------------------------------------------------------------------------------

def report_dict(result: IdentifyResult, sources: Sequence[str]) -> dict:
    d: dict = {"sources": list(sources), "samples_used": result.samples.n,
               "dropped": result.samples.dropped,
               "estimates": [{"name": e.name, "value": e.value, "ci": e.ci, "unit": e.unit,
                              "confidence": result.options.confidence}
                             for e in result.estimates()],
               "findings": [vars(f) for f in result.findings]}
    fits = {}
    if result.test1 is not None:
        fits["test1"] = result.test1.fit
        d["max_vane_torque_model_n_m"] = result.test1.max_torque_model
    if result.test2 is not None:
        fits["test2_thrust"], fits["test2_torque"] = result.test2.thrust, result.test2.torque
    d["fits"] = {k: {"n": f.n, "outliers": f.n_outliers, "residual_rms": f.residual_rms,
                     "residual_max": f.residual_max, "r2": f.r2,
                     "coefficients": dict(zip(f.names, f.coef.tolist(), strict=True)),
                     "ci": dict(zip(f.names, f.ci.tolist(), strict=True))} for k, f in fits.items()}
    return d


# --- command line -------------------------------------------------------------------------------

def _triple(text: str) -> tuple[float, float, float]:
    parts = [float(x) for x in text.replace(" ", "").split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three comma-separated numbers")
    return parts[0], parts[1], parts[2]


def _tests(text: str) -> tuple[int, ...]:
    try:
        t = tuple(sorted({int(x) for x in text.split(",")}))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 1, 2 or 1,2") from exc
    if not t or any(x not in (1, 2) for x in t):
        raise argparse.ArgumentTypeError(f"{text!r}: expected 1, 2 or 1,2")
    return t


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="identify", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="CSV columns: " + ", ".join(rig_data.CSV_COLUMNS))
    ap.add_argument("logs", nargs="*", type=Path, help="bag directories, .mcap or .csv files")
    ap.add_argument("-o", "--out", type=Path, default=Path("identified.yaml"),
                    help="parameter file to write (default identified.yaml)")
    ap.add_argument("--prior", type=Path, default=None,
                    help="vehicle parameter file whose other values are kept (default: the "
                         "package's config/ductopus.yaml)")
    ap.add_argument("--plots", type=Path, default=None, help="directory for the fit plots")
    ap.add_argument("--tests", type=_tests, default=(1, 2), help="which tests to fit: 1, 2 or 1,2")
    ap.add_argument("--command-topic", default=COMMAND_TOPIC)
    ap.add_argument("--wrench-topic", default=WRENCH_TOPIC)
    ap.add_argument("--time-source", choices=("log", "header"), default="log",
                    help="message time: the recorder's receive time (one clock for both "
                         "streams; default) or the header stamps")
    d = IdentifyOptions()
    ap.add_argument("--mount-rpy-deg", type=_triple, default=d.mount_rpy_deg,
                    help="body FRD frame in the sensor frame, ZYX roll,pitch,yaw deg (default "
                         "0,0,0: inverted vehicle, nose along sensor x, z-up sensor)")
    ap.add_argument("--mount-offset-m", type=_triple, default=d.mount_offset_m,
                    help="body reference point in the sensor frame, m (default 0,0,0)")
    ap.add_argument("--settle-s", type=float, default=d.settle_s)
    ap.add_argument("--outlier-threshold", type=float, default=d.outlier_threshold)
    ap.add_argument("--confidence", type=float, default=d.confidence)
    ap.add_argument("--speed-scale", type=float, default=1.0, help="multiply rotor speeds "
                    "(rpm -> rad/s: 0.10472)")
    ap.add_argument("--vane-scale", type=float, default=1.0, help="multiply vane angles")
    ap.add_argument("--force-scale", type=float, default=1.0, help="multiply forces (mN: 0.001)")
    ap.add_argument("--torque-scale", type=float, default=1.0,
                    help="multiply torques (N mm: 0.001)")
    ap.add_argument("--make-synthetic", type=Path, default=None, metavar="PATH",
                    help="write a synthetic bench session (bag directory, or CSV with --csv) "
                         "from the prior's model plus sensor noise and bias, then exit")
    ap.add_argument("--csv", action="store_true", help="with --make-synthetic: write CSV")
    ap.add_argument("--seed", type=int, default=1, help="with --make-synthetic: noise seed")
    ap.add_argument("--monte-carlo", type=int, default=0, metavar="N",
                    help="benchmark: identify N synthetic sessions (prior = truth, seeds 1..N) "
                         "and print percentiles of the relative errors, then exit")
    ap.add_argument("--noise-scale", type=float, default=1.0,
                    help="with --monte-carlo: multiply the sensor noise")
    return ap


def monte_carlo(prior, runs: int, noise_scale: float, opts: IdentifyOptions) -> int:
    """Recovery errors over many synthetic sessions (a benchmark, not a test)."""
    from ..core.offline.identify import recovery_errors

    base = RigConfig()
    errors: dict[str, list[float]] = {}
    sim_s, fit_s = [], []
    for seed in range(1, runs + 1):
        cfg = replace(base, seed=seed, force_noise_n=base.force_noise_n * noise_scale,
                      torque_noise_n_m=base.torque_noise_n_m * noise_scale)
        t0 = time.perf_counter()
        log = rig_data.simulate(prior, cfg)
        t1 = time.perf_counter()
        result = identify(log, prior, opts)
        fit_s.append(time.perf_counter() - t1)
        sim_s.append(t1 - t0)
        for k, e in recovery_errors(result, prior).items():
            errors.setdefault(k, []).append(abs(e))
    print(f"identify Monte-Carlo: {runs} synthetic bench sessions, noise x{noise_scale:g} "
          f"(F {base.force_noise_n * noise_scale:g} N, T {base.torque_noise_n_m * noise_scale:g} "
          "N m per axis), biases and weight on the sensor")
    print(f"{'coefficient':<16}{'p50 |err| %':>12}{'p95 |err| %':>12}{'max |err| %':>12}")
    for k, v in errors.items():
        a = np.array(v) * 100
        print(f"{k:<16}{np.percentile(a, 50):>12.4f}{np.percentile(a, 95):>12.4f}{a.max():>12.4f}")
    print(f"time per session: simulate p50 {np.median(sim_s) * 1e3:.0f} ms, identify p50 "
          f"{np.median(fit_s) * 1e3:.0f} ms, p95 {np.percentile(fit_s, 95) * 1e3:.0f} ms")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        prior_path = args.prior
        if prior_path is None:
            cfg = default_config_dir()
            prior_path = cfg / "ductopus.yaml" if cfg else None
        prior = load_vehicle(prior_path)
    except ParameterError as exc:
        print(f"[identify] bad prior parameter file: {exc}", file=sys.stderr)
        return 1
    prior_src = str(prior_path) if prior_path else "built-in defaults"
    if args.make_synthetic is not None:
        log = rig_data.simulate(prior, RigConfig(seed=args.seed))
        if args.csv:
            rig_data.write_csv(log, args.make_synthetic,
                                 comment=f"synthetic bench session from {prior_src}")
        else:
            rig_data.write_bag(log, args.make_synthetic, args.command_topic, args.wrench_topic)
        print(f"[identify] wrote a synthetic bench session to {args.make_synthetic} "
              f"({log.cmd_t_s.size} commands, {log.ft_t_s.size} F/T samples, true values from "
              f"{prior_src})")
        return 0
    if args.monte_carlo > 0:
        return monte_carlo(prior, args.monte_carlo, args.noise_scale, IdentifyOptions())
    if not args.logs:
        print("[identify] no log given: identify BAG_OR_CSV [...] --out FILE", file=sys.stderr)
        return 1
    try:
        opts = IdentifyOptions(settle_s=args.settle_s, mount_rpy_deg=args.mount_rpy_deg,
                               mount_offset_m=args.mount_offset_m,
                               outlier_threshold=args.outlier_threshold,
                               confidence=args.confidence)
        from ..core.util.params import from_flat, to_flat
        opts = from_flat(IdentifyOptions, to_flat(opts))
        logs = [read_log(p, args.command_topic, args.wrench_topic, args.time_source)
                for p in args.logs]
    except (InputError, ParameterError, OSError) as exc:
        print(f"[identify] {exc}", file=sys.stderr)
        return 1
    log = rescale(concatenate(logs), args.speed_scale, args.vane_scale, args.force_scale,
                  args.torque_scale)
    sources = [str(p) for p in args.logs]
    try:
        result = identify(log, prior, opts, args.tests)
    except BadLogError as exc:
        print("[identify] REFUSED: the bench log cannot be fitted honestly:", file=sys.stderr)
        for f in exc.findings:
            print(f"  {f}", file=sys.stderr)
        return 2
    print(result.summary())
    text = parameter_file_text(result, sources, prior_src,
                               stamp=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    try:
        check = load_vehicle(args.out)
    except ParameterError as exc:  # never hand out a file the nodes would refuse
        print(f"[identify] the written file {args.out} does not validate: {exc}", file=sys.stderr)
        return 1
    report_path = args.out.with_suffix(".report.json")
    report_path.write_text(json.dumps(report_dict(result, sources), indent=2))
    print(f"[identify] wrote {args.out} (validated: c_tz {list(check.rotor.c_tz)}, c_mz "
          f"{list(check.rotor.c_mz)}, c_m_delta {check.vane.c_m_delta:.6g}, deflection_max "
          f"{check.vane.deflection_max:.4g}) and {report_path}")
    if args.plots is not None:
        for p in write_plots(result, args.plots):
            print(f"[identify] plot {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
