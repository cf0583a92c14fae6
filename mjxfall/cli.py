"""The command line: ``mjxfall scene``, ``plan``, ``sweep`` and ``report``.

Every user error ends in one line on stderr (``error: <file>: <field>: ...``)
and exit code 2; no partial output is left behind.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys
from typing import Annotated, Optional

import typer

from mjxfall.store import StoreError
from mjxfall.sweep.config import ConfigError
from mjxfall.sweep.watchdog import DEFAULT_STALL_TIMEOUT_S

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Direction-changing fall control of humanoid robots among objects, in batch (JAX + MuJoCo MJX).",
)

EXIT_USAGE = 2


@app.callback()
def _root() -> None:
    """Direction-changing fall control of humanoid robots among objects, in batch (JAX + MuJoCo MJX)."""


class UserError(Exception):
    """A one-line error for the user (bad input), exit code 2."""


@app.command()
def scene(
    scene_file: Annotated[pathlib.Path, typer.Argument(help="Scene TOML file (see sweeps/figure1_scene.toml).")],
    out: Annotated[pathlib.Path, typer.Option("--out", "-o", help="PNG to write.")] = pathlib.Path("out/scene.png"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the regions as JSON.")] = False,
    w1: Annotated[float, typer.Option(help="Weight of the region-width score term, in [0, 1).")] = 0.5,
) -> None:
    """Safe fall regions and scores of a scene: printed, and drawn to PNG."""
    import numpy as np

    from mjxfall.kernels.geometry import safe_fall_regions
    from mjxfall.kernels.scoring import score_directions
    from mjxfall.report import plots

    if not 0.0 <= w1 < 1.0:
        raise UserError(f"--w1: must be in [0, 1) (got {w1})")
    if out.suffix.lower() != ".png":
        raise UserError(f"--out: must end in .png (got {out})")
    spec = load_scene_or_fail(scene_file)
    objects = spec.scene.object_array()
    radius, height, reach_factor = spec.robot.radius, spec.robot.height, spec.scene.reach_factor
    regions = safe_fall_regions(objects, radius, height, reach_factor)
    theta = np.linspace(0.0, 2 * np.pi, 721)
    scores = np.asarray(score_directions(theta, regions, w1))
    valid = np.asarray(regions.valid)
    rows = [
        {
            "start_deg": float(np.degrees(s)),
            "width_deg": float(np.degrees(w)),
            "bisector_deg": float(np.degrees(b)),
        }
        for s, w, b in zip(
            np.asarray(regions.start)[valid], np.asarray(regions.width)[valid], np.asarray(regions.bisector)[valid]
        )
    ]
    names = [o.name for o in spec.scene.objects]
    fig = plots.scene_figure(
        objects, names, radius, reach_factor * height, regions, theta, scores, f"scene '{spec.scene.name}': safe fall regions"
    )
    plots.save_figure(fig, out)
    if as_json:
        typer.echo(json.dumps({"scene": spec.scene.name, "regions": rows, "picture": str(out)}, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"safe fall regions of '{spec.scene.name}' ({len(rows)} of them)")
    for col in ("region", "start (deg)", "width (deg)", "bisector (deg)"):
        table.add_column(col, justify="right")
    for i, row in enumerate(rows):
        table.add_row(str(i), f"{row['start_deg']:.1f}", f"{row['width_deg']:.1f}", f"{row['bisector_deg']:.1f}")
    console = Console()
    console.print(table)
    console.print(f"picture: {out}")


@app.command()
def plan(
    scene_file: Annotated[pathlib.Path, typer.Option("--scene", help="Scene TOML file.")] = pathlib.Path(
        "sweeps/figure1_scene.toml"
    ),
    direction: Annotated[float, typer.Option(help="Push direction, deg counter-clockwise from forward.")] = 0.0,
    force: Annotated[float, typer.Option(help="Push force, N.")] = 230.0,
    duration: Annotated[float, typer.Option(help="Push duration, s.")] = 0.1,
    height: Annotated[Optional[float], typer.Option(help="Height of the push above the ground, m (default: CoM height).")] = None,
    out: Annotated[pathlib.Path, typer.Option("--out", "-o", help="PNG to write.")] = pathlib.Path("out/plan.png"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the plan as JSON.")] = False,
    model: Annotated[
        Optional[pathlib.Path],
        typer.Option(help="Robot spec TOML (e.g. models/asimo_like.toml): take the planner's robot figures from its MJCF."),
    ] = None,
) -> None:
    """Plan the fall of one push and draw it (the paper's Figure 1 view)."""

    if not math.isfinite(direction):
        raise UserError(f"--direction: must be a finite number of degrees (got {direction})")
    if not (math.isfinite(force) and force > 0):
        raise UserError(f"--force: must be a positive number of newtons (got {force})")
    if not (math.isfinite(duration) and 0 < duration <= 2.0):
        raise UserError(f"--duration: must be in (0, 2] s (got {duration})")
    if height is not None and not (math.isfinite(height) and height > 0):
        raise UserError(f"--height: must be a positive number of metres (got {height})")
    if out.suffix.lower() != ".png":
        raise UserError(f"--out: must end in .png (got {out})")
    spec = load_scene_or_fail(scene_file)
    robot = None
    if model is not None:
        from mjxfall.robot import RobotSpecError, load_robot

        from mjxfall.sim.model_check import support_check

        try:
            robot = load_robot(None, model).planner_params()
        except RobotSpecError as exc:
            raise UserError(str(exc)) from None
        support = support_check(robot)
        if not support.ok:
            raise UserError(f"--model: {model}: {support.name}: {support.value}; fix: {support.fix}")
    standing = float(robot.height) if robot is not None else float(spec.robot.height)
    if height is not None and height > standing:
        raise UserError(f"--height: a push at {height:g} m is above the robot (standing height {standing:.3f} m)")

    from mjxfall.report import plots
    from mjxfall.sweep.single import plan_one

    report, pic = plan_one(spec, direction, force, duration, height, robot=robot)
    fig = plots.plan_figure(pic.objects, pic.names, pic.robot_radius, pic.reach, pic.plan, pic.state, pic.path,
                            pic.sole_half_extents, pic.title, pic.labels, w1=pic.w1)
    plots.save_figure(fig, out)
    report["picture"] = str(out)
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    push = report["push"]
    console.print(
        f"push {push['force_n']:.0f} N for {push['duration_s']:.2f} s towards {push['direction_deg']:.0f} deg "
        f"on scene '{report['scene']}'"
    )
    if not report["fall_triggered"]:
        console.print("no fall: the capture point stays inside the support polygon (the robot recovers)")
        console.print(f"picture: {out}")
        return
    p = report["plan"]
    console.print(
        f"control trigger at {report['control_trigger_time_s']:.2f} s ({'steady' if report['steady'] else 'time limit'}); "
        f"{report['n_safe_regions']} safe region(s)"
    )
    table = Table(title="candidates (valid ones, best first)")
    for col in ("#", "strategy", "target (m)", "direction (deg)", "score", "touchdown (s)"):
        table.add_column(col, justify="right")
    valid = [c for c in report["candidates"] if c["valid"]]
    for c in sorted(valid, key=lambda c: math.inf if c["score"] is None else c["score"])[:12]:
        target = "" if c["target_m"] is None else f"({c['target_m'][0]:+.2f}, {c['target_m'][1]:+.2f})"
        table.add_row(str(c["index"]), c["strategy"], target, f"{c['direction_deg']:.1f}", _fmt_score(c["score"]),
                      f"{c['time_s']:.2f}")
    console.print(table)
    shaping = f", partial inertia shaping towards {p['desired_direction_deg']:.1f} deg" if p["partial_shaping"] else ""
    flag = " (unavoidable: no safe region)" if p["unavoidable"] else ""
    flag += " (step target refined off the grid)" if p["step_refined"] else ""
    if p["catches_fall"]:
        console.print(f"chosen: [bold]{p['strategy']}[/bold] -> the step catches the fall (no touchdown predicted)")
    else:
        console.print(
            f"chosen: [bold]{p['strategy']}[/bold] -> falls towards {p['predicted_direction_deg']:.1f} deg, "
            f"score {_fmt_score(p['predicted_score'])}{shaping}{flag}"
        )
    console.print(f"picture: {out}")


@app.command("check-model")
def check_model(
    spec_file: Annotated[pathlib.Path, typer.Argument(help="Robot spec TOML (e.g. models/asimo_like.toml).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the checks as JSON.")] = False,
    stand_s: Annotated[float, typer.Option(help="Length of the unpushed stand test, s.")] = 2.5,
    use_mjx: Annotated[bool, typer.Option("--mjx/--no-mjx", help="Also run the stand test in MJX (compiles).")] = True,
) -> None:
    """Check a humanoid for mjxfall: its figures, MJX compatibility, a stand test in MuJoCo C and MJX.

    Exits 1 with one line per problem (and a suggested fix) on stderr.
    """
    import contextlib

    with contextlib.redirect_stdout(sys.stderr):  # mujoco.mjx prints to stdout when MuJoCo Warp is absent
        import mujoco.mjx  # noqa: F401
    from mjxfall.robot import RobotSpecError, load_robot

    if not (math.isfinite(stand_s) and 0 < stand_s <= 30):
        raise UserError(f"--stand-s: must be in (0, 30] s (got {stand_s})")
    try:
        robot = load_robot(None, spec_file)
    except RobotSpecError as exc:
        raise UserError(str(exc)) from None
    from mjxfall.sim.model_check import check_model as run_checks

    result = run_checks(robot, stand_s=stand_s, use_mjx=use_mjx)
    if as_json:
        typer.echo(json.dumps(result.as_json(), indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        console = Console()
        fig = Table(title=f"robot '{result.name}' ({result.spec})")
        fig.add_column("figure")
        fig.add_column("value", justify="right")
        for key, value in result.figures.items():
            fig.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
        console.print(fig)
        table = Table(title="checks")
        for col in ("check", "result", "verdict"):
            table.add_column(col)
        for c in result.checks:
            table.add_row(c.name, c.value, "ok" if c.ok else "[bold red]problem[/bold red]")
        console.print(table)
    for c in result.problems:
        print(f"problem: {result.name}: {c.name}: {c.value}; fix: {c.fix}", file=sys.stderr)
    if result.problems:
        raise typer.Exit(code=1)


def _fmt_score(score) -> str:
    """A candidate's score for the table; None (JSON's infinity: the direction is in no safe region) as "inf"."""
    return "inf" if score is None else f"{score:.3f}"


@app.command()
def sweep(
    config_file: Annotated[pathlib.Path, typer.Argument(help="Sweep TOML file (see sweeps/quick.toml).")],
    out: Annotated[pathlib.Path, typer.Option("--out", "-o", help="Dataset folder (hive-partitioned Parquet).")],
    tier: Annotated[
        Optional[str], typer.Option(help="plan | validate | oracle (default: the file's [sweep] tier).")
    ] = None,
    impl: Annotated[
        Optional[str], typer.Option(help="jax | warp: the MJX implementation of the validate and oracle tiers "
                                         "(default: the file's [sim] impl; warp: pip install 'mjxfall\\[warp]').")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Start over: delete the dataset in --out first.")] = False,
    backend: Annotated[str, typer.Option(help="local | ray (Ray tasks; pip install 'mjxfall\\[ray]').")] = "local",
    ray_address: Annotated[
        Optional[str], typer.Option(help="Ray cluster address (default: start a local one).")
    ] = None,
    ray_cpus: Annotated[Optional[int], typer.Option(help="CPUs of a local Ray cluster.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    stall_timeout: Annotated[
        float, typer.Option(help="Seconds a shard may go without progress (no new stage, CPU idle) before the sweep "
                                 "ends with an error, keeping the finished shards; 0: never (local backend).")
    ] = DEFAULT_STALL_TIMEOUT_S,
) -> None:
    """Run a grid of pushes into a Parquet dataset; resumes an interrupted run by default."""
    from rich.console import Console

    from mjxfall import store
    from mjxfall.sweep.backends import BACKENDS, run_sweep
    from mjxfall.sweep.config import load_sweep

    if backend not in BACKENDS:
        raise UserError(f"--backend: must be one of {', '.join(BACKENDS)} (got {backend!r})")
    if not math.isfinite(stall_timeout) or stall_timeout < 0:
        raise UserError(f"--stall-timeout: must be a number of seconds >= 0 (got {stall_timeout})")
    if ray_cpus is not None and ray_cpus < 1:
        raise UserError(f"--ray-cpus: must be >= 1 (got {ray_cpus})")
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise UserError("--backend ray: Ray is not installed (pip install 'mjxfall[ray]')")
    config = load_sweep(config_file, tier, impl)
    if config.tier == "oracle":
        from mjxfall.sweep.runner import oracle_available

        if not oracle_available():
            raise UserError("--tier oracle: mjxfall.sim.oracle is not available in this installation")
    from mjxfall.sweep.runner import check_models_run_in_mjx

    check_models_run_in_mjx(config)
    from mjxfall.sweep.devices import chunk_multiple

    ndev = chunk_multiple()
    if config.chunk_size % ndev:
        raise UserError(
            f"{config_file}: sweep.chunk_size: {config.chunk_size} is not a multiple of the {ndev} local devices"
        )
    dataset = store.Dataset(out)
    try:
        state = dataset.check(config, force)
    except store.StoreError as exc:
        raise UserError(str(exc)) from None
    console = Console(stderr=True)
    if state == "resume":
        console.print(f"resuming the sweep in {out} (config sha256 {config.sha256[:12]})")
    stats = run_sweep(config, dataset, force=force, backend=backend, progress=not quiet, console=console,
                      ray_address=ray_address, ray_num_cpus=ray_cpus, stall_timeout_s=stall_timeout)
    _print_sweep_summary(config, out, stats)


def _print_sweep_summary(config, out: pathlib.Path, stats) -> None:
    from rich.console import Console
    from rich.table import Table

    from mjxfall import store
    from mjxfall.report.tables import COUNT_LABELS, outcome_counts

    console = Console()
    frame = store.read_dataset(out)
    counts = outcome_counts(frame)
    table = Table(title=f"sweep '{config.name}', {config.tier} tier: {len(frame)} pushes")
    table.add_column("outcome")
    table.add_column("pushes", justify="right")
    for key, value in counts.items():
        table.add_row(COUNT_LABELS.get(key, key), str(value))
    console.print(table)
    rate = f"{stats.rate:,.1f} pushes/s" if stats.rate else "n/a (every shard compiled)"
    console.print(
        f"shards: {stats.ran_shards} run, {stats.skipped_shards} already done (of {stats.total_shards}); "
        f"compile about {stats.compile_s:.1f} s; throughput {rate}; wall {stats.wall_s:.1f} s"
    )
    from mjxfall.sim import executables

    if executables.folder() is not None:
        kept = executables.STATS
        console.print(f"MJX passes: {kept['loaded']} executables loaded from {executables.folder()}, "
                      f"{kept['compiled']} compiled and kept there, {kept['not kept']} compiled and not kept")
    console.print(f"dataset: {out}/ ({len(store.shard_files(out))} Parquet files, manifest {out / store.MANIFEST})")


@app.command()
def report(
    results: Annotated[pathlib.Path, typer.Argument(help="Dataset folder written by mjxfall sweep.")],
    out: Annotated[pathlib.Path, typer.Option("--out", "-o", help="Report folder (report.html, report.md, PNGs).")],
    filmstrip: Annotated[
        bool, typer.Option("--filmstrip/--no-filmstrip", help="Render a MuJoCo filmstrip of one push (needs GL).")
    ] = True,
    title: Annotated[Optional[str], typer.Option(help="Report title.")] = None,
) -> None:
    """Robustness report: polar success maps, strategy and prediction-error maps, tables (HTML + Markdown)."""
    from mjxfall.report.build import ReportError, build_report

    try:
        paths = build_report(results, out, filmstrip=filmstrip, title=title)
    except ReportError as exc:
        raise UserError(str(exc)) from None
    typer.echo(f"report: {paths['report.html']} (self-contained) and {paths['report.md']} "
               f"({len(paths) - 2} PNGs beside it)")


def load_scene_or_fail(path: pathlib.Path):
    from mjxfall.sweep.config import load_scene

    return load_scene(path)


def main(argv: Optional[list[str]] = None) -> int:
    """Console entry point: run the app, turning user errors into one line and exit 2."""
    command = typer.main.get_command(app)
    try:
        code = command.main(args=argv, prog_name="mjxfall", standalone_mode=False)
        if isinstance(code, int) and code:  # a command's typer.Exit(code), returned by click here
            return code
    except (ConfigError, UserError, StoreError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (typer.Abort, KeyboardInterrupt):
        print("error: interrupted", file=sys.stderr)
        return 130
    except typer.Exit as exc:
        return exc.exit_code
    except typer.TyperException as exc:
        message = " ".join(exc.format_message().split())
        print(f"error: {message}", file=sys.stderr)
        return EXIT_USAGE
    return 0


if __name__ == "__main__":
    sys.exit(main())
