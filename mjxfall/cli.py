"""The command line: ``mjxfall scene``, and more as the layers land.

Every user error ends in one line on stderr (``error: <file>: <field>: ...``)
and exit code 2; no partial output is left behind.
"""

from __future__ import annotations

import json
import pathlib
import sys
from typing import Annotated, Optional

import typer

from mjxfall.sweep.config import ConfigError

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


def load_scene_or_fail(path: pathlib.Path):
    from mjxfall.sweep.config import load_scene

    return load_scene(path)


def main(argv: Optional[list[str]] = None) -> int:
    """Console entry point: run the app, turning user errors into one line and exit 2."""
    command = typer.main.get_command(app)
    try:
        command.main(args=argv, prog_name="mjxfall", standalone_mode=False)
    except (ConfigError, UserError) as exc:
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
