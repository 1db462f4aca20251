"""A teaching session by mouse, in one process, with the viewer open (run by test_viewer.py under Xvfb).

``python -m tests.sim_bridge.viewer_session OUT_DIR`` needs DISPLAY and MUJOCO_GL=glfw. The plant
(free scene) and :class:`services.policy.teaching.TeachingSession` step at 100 Hz of robot time; the viewer
syncs every 1/30 s of robot time (its clock is the robot's, 10 ms a tick, so the run is repeatable). The mouse drag
is injected where the window's mouse handler puts it, in the viewer's ``perturb`` (select a body,
``mjv_initPerturb``, then move ``refselpos`` as a Ctrl + right-drag does), and reaches the plant only
through :class:`sim_bridge.viewer.PlantViewer`. It writes ``OUT_DIR/viewer.png`` (a screenshot of the
X display) and prints one JSON line of measurements.
"""

from __future__ import annotations

import json
import os
import sys
import time

import mujoco
import numpy as np

from ilosa import PolicyConfig
from services.policy.teaching import TeachingSession
from sim_bridge import PandaSim
from sim_bridge.viewer import Overlay, PlantViewer

DRAG = np.array([0.0, 0.12, 0.04])  # where the mouse takes the hand, from its start [m]


def state_of(sim: PandaSim, k: int) -> dict:
    st = sim.state()
    return {"seq": k, "t": float(st.t), "tcp_pos": st.tcp_pos, "tcp_quat": st.tcp_quat, "q": st.q}


def main(out: str) -> int:
    sim = PandaSim("free", seed=0)
    # the viewer's clock: robot time that never goes back (the sim's own clock restarts at sim.reset())
    k = 0
    viewer = PlantViewer(sim, rate_hz=30.0, clock=lambda: 0.01 * k)
    session = TeachingSession(PolicyConfig(n_restarts=2), seed=0)
    trail: list[np.ndarray] = []
    body = sim._h.body

    def tick(n: int = 1, drag=None, draw_every: int = 1) -> list[np.ndarray]:
        """``n`` ticks of 10 ms; the window is offered a sync every ``draw_every`` ticks (it syncs at most at 30 Hz
        of robot time): every tick while the mouse pulls (the mouse point reaches the plant at a sync), every 10th (10 Hz)
        where only the picture changes, which llvmpipe draws at a cost."""
        nonlocal k
        xs = []
        for i in range(n):
            st = state_of(sim, k)
            if drag is not None:
                drag(st["t"])
            cmd = session.tick(st, [], [])
            sim.command(cmd["attractor"], cmd["stiffness"], attractor_quat=cmd["attractor_quat"],
                        nullspace_q=cmd["nullspace_q"], nullspace_stiffness=cmd["nullspace_stiffness"],
                        mode=cmd["mode"])
            if session.mode == "recording":
                trail[:] = [np.asarray(p) for p in session.demos[-1]]
            if i % draw_every == 0:
                viewer.update(Overlay(attractor=np.asarray(cmd["attractor"]),
                                      stiffness=np.asarray(cmd["stiffness"]),
                                      variance=session.last_variance if session.mode == "executing" else None,
                                      trail=trail, text=[("policy", session.mode), ("plant", cmd["mode"])]))
            sim.step(10)
            xs.append(np.array(st["tcp_pos"]))
            k += 1
        return xs

    pert = viewer.handle.perturb

    def grab() -> np.ndarray:
        """Double-click on the hand and start a Ctrl + right-drag: what the window's mouse handler does."""
        with viewer.handle.lock():
            pert.select = body
            pert.localpos[:] = 0.0
            pert.active = int(mujoco.mjtPertBit.mjPERT_TRANSLATE)
            scn = mujoco.MjvScene(sim.model, 2000)  # the window's scene: its camera sets the drag's scale
            mujoco.mjv_updateScene(sim.model, viewer.mirror, viewer.handle.opt, None, viewer.handle.cam,
                                   int(mujoco.mjtCatBit.mjCAT_ALL), scn)
            mujoco.mjv_initPerturb(sim.model, viewer.mirror, scn, pert)
            return np.array(pert.refselpos)

    def release() -> None:
        with viewer.handle.lock():
            pert.active = 0
            pert.select = 0

    def drag_along(start: np.ndarray, t0: float, duration: float, offset: np.ndarray):
        def move(t: float) -> None:
            s = min(1.0, max(0.0, (t - t0) / duration))
            s = 3 * s**2 - 2 * s**3
            with viewer.handle.lock():
                pert.refselpos[:] = start + s * offset
        return move

    tick(100, draw_every=10)  # 1 s holding
    x_start = sim.state().tcp_pos.copy()

    # record: the mouse drags the hand
    session.handle("record")
    t0 = float(sim.data.time)
    ref0 = grab()
    wrenches = []
    recorded_tcp = []
    for _ in range(30):
        recorded_tcp += tick(10, drag_along(ref0, t0, 2.5, DRAG))
        wrenches.append(float(np.linalg.norm(viewer.wrench[:3])))
    release()
    recorded_tcp += tick(30)
    session.handle("train")
    session.handle("goal", state_of(sim, k))  # the hand let go at the end: mark it the goal, as the paper's teacher does
    demo = np.asarray(session.trained_demos[-1].x)
    wrench_during_drag = max(wrenches)

    # execute from the demonstration's start: the policy reproduces the motion
    sim.reset()
    session.handle("execute", state_of(sim, k))
    executed = tick(600, draw_every=10)
    ex = np.asarray(executed)

    # screenshot while the policy executes: attractor, stiffness arrows and the demonstration drawn
    from PIL import ImageGrab

    deadline = time.monotonic() + 60.0
    shot = None
    while time.monotonic() < deadline:  # llvmpipe takes a while for the first frames
        tick(10)
        time.sleep(0.2)
        img = np.asarray(ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).convert("RGB"))
        if img.std() > 10 and viewer.syncs > 20:
            shot = img
            break
    ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).save(os.path.join(out, "viewer.png"))

    def dist_to_demo(p):
        return float(np.min(np.linalg.norm(demo - p, axis=1)))

    path_error = max(dist_to_demo(p) for p in ex)
    end_error = float(np.linalg.norm(ex[-1] - demo[-1]))

    # the same drag during execution is a disturbance the policy resists
    x_before = sim.state().tcp_pos.copy()
    t1 = float(sim.data.time)
    ref1 = grab()
    disturbed = np.asarray(tick(200, drag_along(ref1, t1, 0.5, np.array([0.0, -0.10, 0.0]))))
    release()
    recovered = np.asarray(tick(10) + tick(290, draw_every=10))  # the window lets go at its next sync, as before
    deviation = float(np.max(np.linalg.norm(disturbed - x_before, axis=1)))
    back = float(np.linalg.norm(recovered[-1] - x_before))

    print(json.dumps({
        "tcp_moved_by_drag": float(np.linalg.norm(recorded_tcp[-31] - x_start)),
        "drag": float(np.linalg.norm(DRAG)),
        "demo_samples": int(len(demo)), "demo_path": float(np.sum(np.linalg.norm(np.diff(demo, axis=0), axis=1))),
        "demo_end": demo[-1].tolist(), "start": x_start.tolist(),
        "demo_is_tcp_motion": float(np.max([np.min(np.linalg.norm(np.asarray(recorded_tcp) - d, axis=1))
                                            for d in demo])),
        "wrench_during_drag_N": wrench_during_drag,
        "path_error": path_error, "end_error": end_error,
        "disturbance_deviation": deviation, "recovered_error": back,
        "screenshot_std": float(shot.std()) if shot is not None else 0.0,
        "syncs": viewer.syncs, "viewer_running": viewer.running,
    }))
    sys.stdout.flush()
    viewer.release()
    # no viewer.close(): tearing GLFW down while the window's thread swaps buffers crashes the process on
    # Xvfb (GLXBadDrawable, exit 139) after everything is measured; the X server cleans the window up
    os._exit(0)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
