"""A filmstrip of one push rendered with MuJoCo (``mujoco.Renderer``), where a GL backend exists.

The replay runs in MuJoCo C: the push through ``xfrc_applied`` on the trunk
(at the trunk CoM), the joint PD holding the nominal pose (the balance
controller, then the locked joints of the baseline, approximately: the joints
are held at the nominal angles, not at the angles of the fall trigger), motors
off past the maximum inclination. It shows the baseline fall among the scene's
objects (drawn as cylinders); the controller's strategy is not replayed.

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

FRAMES = 6
WIDTH, HEIGHT = 320, 240


def render_filmstrip(spec_path: str, push: dict, objects: list, out_png: str, horizon: float = 1.6,
                     max_inclination_deg: float = 60.0) -> dict:
    """Simulate and render (in this process: MUJOCO_GL must be set before mujoco is imported)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco

    from mjxfall.robot import load_robot, nominal_data

    robot = load_robot(None, spec_path)
    m = robot.mj_model
    d = nominal_data(robot)
    dt = m.opt.timestep
    n_steps = int(round(horizon / dt))
    times = np.linspace(0.0, horizon, FRAMES)
    frame_steps = set(int(round(t / dt)) for t in times)
    q_nom = robot.nominal_qpos[robot.qpos_adr]
    direction = np.radians(push["direction_deg"])
    force = push["force_n"] * np.array([np.cos(direction), np.sin(direction), 0.0])
    push_steps = int(round(push["duration_s"] / dt))
    off = False
    renderer = mujoco.Renderer(m, HEIGHT, WIDTH)
    images = []
    try:
        cam = mujoco.MjvCamera()
        cam.lookat[:] = [0.0, 0.0, 0.6]
        cam.distance = 4.2
        cam.azimuth = 135.0
        cam.elevation = -25.0
        for k in range(n_steps + 1):
            if k in frame_steps:
                renderer.update_scene(d, cam)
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
                images.append((k * dt, renderer.render().copy()))
            if k == n_steps:
                break
            d.xfrc_applied[:] = 0.0
            if k < push_steps:
                d.xfrc_applied[robot.trunk_body, :3] = force
            trunk_z = d.xmat[robot.trunk_body].reshape(3, 3)[:, 2]
            off = off or np.degrees(np.arccos(np.clip(trunk_z[2], -1, 1))) > max_inclination_deg
            q = d.qpos[robot.qpos_adr]
            qd = d.qvel[robot.dof_adr]
            tau = np.clip(robot.kp * (q_nom - q) - robot.kd * qd, -robot.torque_limit, robot.torque_limit)
            ctrl = np.zeros(m.nu)
            ctrl[robot.actuator_ids] = 0.0 if off else tau / robot.actuator_scale
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d)
            if not np.isfinite(d.qpos).all():
                break
    finally:
        renderer.close()
    fig, axes = plt.subplots(1, len(images), figsize=(2.2 * len(images), 2.0))
    for ax, (t, img) in zip(np.atleast_1d(axes), images):
        ax.imshow(img)
        ax.set_title(f"t = {t:.2f} s", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return {"frames": len(images), "backend": os.environ.get("MUJOCO_GL", "")}


def try_render(spec_path: str, push: dict, objects: list, timeout: float = 180.0) -> tuple[bytes | None, str]:
    """Render in a subprocess with each GL backend in turn; (PNG bytes or None, note)."""
    backends = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl", "osmesa"]
    errors = []
    with tempfile.TemporaryDirectory(prefix="mjxfall_film_") as tmp:
        out_png = str(pathlib.Path(tmp) / "film.png")
        job = json.dumps({"spec": spec_path, "push": push, "objects": objects, "out": out_png})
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


def filmstrip_section(frame, manifest: dict):
    from mjxfall.report.build import Image, Section
    from mjxfall.sweep.sweep_config import _find

    sec = Section("Filmstrip", "One push replayed in MuJoCo C and rendered with mujoco.Renderer: the push on the "
                  "trunk, the joints held by the PD at the nominal pose, motors off past the maximum inclination "
                  "(the baseline, approximately; the controller's strategy is not replayed). Objects are drawn as "
                  "cylinders.")
    falls = frame[frame["fall_triggered"].astype(bool)]
    row = (falls if len(falls) else frame).iloc[0]
    cfg = manifest["config"]
    model = next((m for m in cfg["models"] if m["name"] == str(row.get("model", ""))), cfg["models"][0])
    scene = next((s for s in cfg["scenes"] if s["name"] == str(row.get("scene", ""))), cfg["scenes"][0])
    src = pathlib.Path(manifest.get("source") or ".").resolve().parent
    spec = _find(model["spec"], src)
    if spec is None:
        sec.notes.append(f"No filmstrip: the robot spec {model['spec']!r} was not found on this machine.")
        return sec
    push = {"direction_deg": float(row["push_direction_deg"]), "force_n": float(row["push_force_n"]),
            "duration_s": float(row["push_duration_s"])}
    png, note = try_render(str(spec), push, scene["objects"], timeout=180.0)
    if png is None:
        sec.notes.append("No filmstrip: no OpenGL backend for mujoco.Renderer on this machine (" + note + "). "
                         "Install Debian's libosmesa6 and PyOpenGL and set MUJOCO_GL=osmesa, or use MUJOCO_GL=egl "
                         "on a GPU machine.")
        return sec
    title = f"push_id {int(row['push_id'])}: {push['force_n']:.0f} N towards {push['direction_deg']:.0f} deg"
    sec.images.append(Image("filmstrip.png", title, note, png))
    return sec


if __name__ == "__main__":
    job = json.loads(sys.argv[1])
    info = render_filmstrip(job["spec"], job["push"], job["objects"], job["out"])
    print(json.dumps(info))
