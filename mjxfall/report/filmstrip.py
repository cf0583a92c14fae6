"""A filmstrip of one push: its MJX trajectories replayed, rendered with MuJoCo (``mujoco.Renderer``).

The frames are the simulation's own: ``mjxfall.sweep.replay.replay_push``
runs the push's shard again in MJX with ``qpos`` recorded (same config,
controller variant and batch shape as the sweep) and checks that the re-run
gives the row's outcome; each frame sets that ``qpos`` in MuJoCo C, runs the
kinematics only (``mj_kinematics``; no physics) and renders it. Two rows:
the baseline (no controller) and the controller, side by side in time. The
scene's objects are drawn as cylinders; every geom group is drawn, so models
whose collision geoms sit in group 3 are seen too.

Rendering needs OpenGL: ``MUJOCO_GL=egl`` (a GPU, or Mesa's EGL) or
``MUJOCO_GL=osmesa`` (Debian's ``libosmesa6`` and PyOpenGL: CPU only). The
backend is chosen when MuJoCo is imported, so each is tried in a subprocess
(``python -m mjxfall.report.filmstrip``); when none works the report says so.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

from mjxfall.report.sections import Image, Section
from mjxfall.sweep.config import ResolvedSweep, model_spec_path

FRAMES = 6
WIDTH, HEIGHT = 320, 240


def render_frames(spec_path: str, rows: dict, times: np.ndarray, objects: list, out_png: str) -> dict:
    """Render ``{title: (F, nq) qpos frames}`` as one row of FRAMES pictures each (in this process:
    MUJOCO_GL must be set before mujoco is imported)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco

    from mjxfall.robot import load_robot

    robot = load_robot(None, spec_path)
    m = robot.mj_model
    d = mujoco.MjData(m)
    n = len(times)
    picks = np.unique(np.linspace(0, n - 1, FRAMES).round().astype(int))
    renderer = mujoco.Renderer(m, HEIGHT, WIDTH)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1  # every group: collision geoms often sit in group 3
    images = {}
    try:
        cam = mujoco.MjvCamera()
        cam.lookat[:] = [0.0, 0.0, 0.6]
        cam.distance = 4.2
        cam.azimuth = 135.0
        cam.elevation = -25.0
        for title, qpos in rows.items():
            images[title] = []
            for k in picks:
                d.qpos[:] = qpos[k]
                mujoco.mj_kinematics(m, d)
                renderer.update_scene(d, cam, option)
                scn = renderer.scene
                for o in objects:
                    if scn.ngeom >= scn.maxgeom or o["radius"] <= 0:
                        continue
                    mujoco.mjv_initGeom(
                        scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER,
                        np.array([o["radius"], o["radius"], o["height"] / 2]),
                        np.array([o["x"], o["y"], robot.floor_z + o["height"] / 2]), np.eye(3).ravel(),
                        np.array([0.55, 0.35, 0.24, 0.75], np.float32),
                    )
                    scn.ngeom += 1
                images[title].append((float(times[k]), renderer.render().copy()))
    finally:
        renderer.close()
    fig, axes = plt.subplots(len(rows), len(picks), figsize=(2.2 * len(picks), 2.1 * len(rows)), squeeze=False)
    for r, (title, frames) in enumerate(images.items()):
        for c, (t, img) in enumerate(frames):
            ax = axes[r, c]
            ax.imshow(img)
            ax.set_title(f"{title}, t = {t:.2f} s" if c == 0 else f"t = {t:.2f} s", fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return {"frames": int(sum(len(v) for v in images.values())), "backend": os.environ.get("MUJOCO_GL", "")}


def try_render(spec_path: str, rows: dict, times: np.ndarray, objects: list, timeout: float = 180.0) -> tuple[bytes | None, str]:
    """Render in a subprocess with each GL backend in turn; (PNG bytes or None, note)."""
    backends = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl", "osmesa"]
    errors = []
    with tempfile.TemporaryDirectory(prefix="mjxfall_film_") as tmp:
        out_png = str(pathlib.Path(tmp) / "film.png")
        frames = str(pathlib.Path(tmp) / "frames.npz")
        np.savez(frames, times=times, **{f"row{i}": q for i, q in enumerate(rows.values())})
        job = json.dumps({"spec": spec_path, "titles": list(rows), "frames": frames, "objects": objects, "out": out_png})
        for backend in backends:
            env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
            try:
                proc = subprocess.run([sys.executable, "-m", "mjxfall.report.filmstrip", job], env=env,
                                      capture_output=True, text=True, timeout=timeout)
            except subprocess.TimeoutExpired:
                errors.append(f"{backend}: timed out")
                continue
            if proc.returncode == 0 and pathlib.Path(out_png).is_file():
                return pathlib.Path(out_png).read_bytes(), f"rendered with MUJOCO_GL={backend}"
            last = (proc.stderr.strip().splitlines() or ["failed"])[-1]
            errors.append(f"{backend}: {last[:160]}")
    return None, "; ".join(errors)


def pick_row(frame):
    """The push to film: a rescued one, else a harmed one, else a controller hit, else the first fall."""
    for col in ("rescued", "harmed", "controller_hit", "fall_triggered"):
        if col in frame.columns:
            hits = frame[frame[col].astype(bool)]
            if len(hits):
                return hits.iloc[0]
    return frame.iloc[0]


def filmstrip_section(frame, config: ResolvedSweep) -> Section:
    """The report's filmstrip section: one push of the dataset (``config``: its typed, resolved config) replayed."""
    from mjxfall.sweep.replay import ReplayError, matches_row, replay_push

    sec = Section("Filmstrip", "One push as MJX simulated it: its shard re-run in MJX with the trajectory "
                  "recorded (the sweep's config, controller variant and batch), each frame's qpos set in MuJoCo "
                  "and rendered with mujoco.Renderer (kinematics only). Top: the baseline (no controller); bottom: "
                  "the controller. Objects are drawn as cylinders.")
    row = pick_row(frame)
    model = next((i for i, m in enumerate(config.models) if m.name == str(row.get("model", ""))), 0)
    scene = next((s for s in config.scenes if s.name == str(row.get("scene", ""))), config.scenes[0])
    try:
        spec = model_spec_path(config, model)
    except Exception as exc:  # a spec not on this machine: say so, keep the report
        sec.notes.append(f"No filmstrip: {exc}")
        return sec
    variant = str(row["controller_variant"]) if "controller_variant" in row else None
    try:
        replay = replay_push(config, int(row["push_id"]), variant)
    except ReplayError as exc:
        sec.notes.append(f"No filmstrip: {exc}")
        return sec
    if not matches_row(replay, row):
        sec.notes.append(f"The MJX re-run of push_id {int(row['push_id'])} does not reproduce its row (baseline "
                         f"{replay.baseline_status}, controller {replay.controller_status} vs {row['baseline_status']}, "
                         f"{row['controller_status']}; a different device or version): the frames show the re-run.")
    rows = {f"baseline ({replay.baseline_status})": replay.baseline_qpos,
            f"controller {replay.variant} ({replay.controller_status})": replay.controller_qpos}
    objects = [o.model_dump() for o in scene.objects]  # JSON for the rendering subprocess
    png, note = try_render(str(spec), rows, replay.times, objects, timeout=180.0)
    if png is None:
        sec.notes.append("No filmstrip: no OpenGL backend for mujoco.Renderer on this machine (" + note + "). "
                         "Install Debian's libosmesa6 and PyOpenGL and set MUJOCO_GL=osmesa, or use MUJOCO_GL=egl "
                         "on a GPU machine.")
        return sec
    title = (f"push_id {int(row['push_id'])}: {float(row['push_force_n']):.0f} N towards "
             f"{float(row['push_direction_deg']):.0f} deg, {row['strategy'] or 'no plan'}")
    sec.images.append(Image("filmstrip.png", title, note, png))
    return sec


if __name__ == "__main__":
    job = json.loads(sys.argv[1])
    data = np.load(job["frames"])
    rows = {t: data[f"row{i}"] for i, t in enumerate(job["titles"])}
    print(json.dumps(render_frames(job["spec"], rows, data["times"], job["objects"], job["out"])))
