"""Evaluated episodes as a recording for the rerun viewer (``.rrd``)::

    python -m rfsr.replay --policy paper --config paper --out episode.rrd
    rerun episode.rrd

On the timeline ``step`` (and ``time``, seconds): every URDF link's frame as
it moves (``world/links/<link>``, its ``<box>``, ``<cylinder>`` and
``<sphere>`` visuals drawn in it; links without visuals, the UR5's arm, are
joined by a line through their origins, ``world/arm``), the tool and target
frames (``world/tool``, ``world/target``; the client body's centre,
``world/client``, for a moving target; the client's bus and panels,
``world/client_body``, where it has a body), and as time series the errors
(``errors/position`` [m], ``errors/orientation`` [rad], ``errors/base_attitude``
[rad]), the safety layer's change (``errors/shield``) and the commands
(``commands/<entry>``, in [-1, 1]); with a grasp (``[grasp]``) also
``grasp/held`` (1 once the client is held), ``grasp/stack_rate`` (the
fastest body's rate but the wheels', deg/s), ``grasp/wheel_margin`` and, at
the step the gripper closes or the capture fails, a ``grasp/events`` text
entry. World frame, metres. Episode ``k`` of a
multi-episode recording lies under ``episode_<k>/``.

Needs the rerun SDK (``pip install "rfsr[replay]"``, a prebuilt wheel).
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Optional

import numpy as np

import rfsr

INSTALL_HINT = (
    "rfsr.replay needs the rerun SDK (a prebuilt wheel): "
    'pip install "rfsr[replay]"  (or: pip install "rerun-sdk>=0.41,<0.42")'
)


def _rerun() -> Any:
    try:
        import rerun
    except ImportError as e:
        raise ImportError(INSTALL_HINT) from e
    return rerun


def _quaternion_of_rpy(rpy: list[float]) -> list[float]:
    """URDF's fixed-axis roll, pitch, yaw as a quaternion (x, y, z, w)."""
    r, p, y = (a / 2 for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]


def visuals(urdf: str) -> dict[str, list[dict[str, Any]]]:
    """Each link's ``<visual>`` primitives: kind (box, cylinder, sphere), its
    sizes [m] and its origin in the link frame."""
    out: dict[str, list[dict[str, Any]]] = {}
    for link in ET.fromstring(urdf).iter("link"):
        shapes = []
        for v in link.findall("visual"):
            origin = v.find("origin")
            xyz = [float(x) for x in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            rpy = [float(x) for x in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            geometry = v.find("geometry")
            for shape in list(geometry) if geometry is not None else []:
                s = {"kind": shape.tag, "center": xyz, "quaternion": _quaternion_of_rpy(rpy)}
                if shape.tag == "box":
                    s["size"] = [float(x) for x in shape.get("size", "0 0 0").split()]
                elif shape.tag in ("cylinder", "sphere"):
                    s["radius"] = float(shape.get("radius", "0"))
                    s["length"] = float(shape.get("length", "0"))
                else:
                    continue  # meshes: not drawn
                shapes.append(s)
        out[link.get("name")] = shapes
    return out


def _log_geometry(rr: Any, rec: Any, root: str, shapes: dict[str, list[dict[str, Any]]]) -> None:
    for link, items in shapes.items():
        for k, s in enumerate(items):
            path = f"{root}/links/{link}/visual_{k}"
            q = rr.Quaternion(xyzw=s["quaternion"])
            if s["kind"] == "box":
                arch = rr.Boxes3D(half_sizes=[[x / 2 for x in s["size"]]], centers=[s["center"]], quaternions=[q], fill_mode="solid")
            elif s["kind"] == "cylinder":
                arch = rr.Cylinders3D(lengths=[s["length"]], radii=[s["radius"]], centers=[s["center"]], quaternions=[q], fill_mode="solid")
            else:
                arch = rr.Ellipsoids3D(half_sizes=[[s["radius"]] * 3], centers=[s["center"]], fill_mode="solid")
            rec.log(path, arch, static=True)


def _transform(rr: Any, pose: np.ndarray) -> Any:
    return rr.Transform3D(translation=pose[:3], quaternion=rr.Quaternion(xyzw=pose[3:]))


def _log_grasp(rr: Any, rec: Any, series: str, info: dict[str, Any], step: int, was_held: bool) -> None:
    """The capture's series at one step, and its events as text."""
    rec.log(f"{series}grasp/held", rr.Scalars(float(info["grasp_held"])))
    rec.log(f"{series}grasp/stack_rate", rr.Scalars(math.degrees(info["stack_rate"])))
    rec.log(f"{series}grasp/wheel_margin", rr.Scalars(info["wheel_margin"]))
    if info["grasp_held"] and not was_held:
        rec.log(f"{series}grasp/events", rr.TextLog(f"step {step}: the gripper closed, the client is held"))
    if info.get("grasp_failure"):
        rec.log(f"{series}grasp/events", rr.TextLog(f"step {step}: capture failed ({info['grasp_failure']})"))


def record(
    policy: rfsr.Policy,
    config: str,
    out: Path,
    seed: int = 0,
    episodes: int = 1,
) -> list[dict[str, Any]]:
    """Runs ``episodes`` deterministic episodes of ``policy`` on ``config``
    (environment seed ``seed``, then the stream's next episodes, as ``learner
    eval``) and writes them to ``out``. Returns each episode's summary
    (steps, success, final errors)."""
    rr = _rerun()
    env = rfsr.Env(config, seed=seed)
    inner = env._env
    names = inner.link_names()
    shapes = visuals(inner.urdf)
    drawn = {link for link, items in shapes.items() if items}
    # The arm as the line through the origins of the links that are not
    # drawn (the UR5's), from the first to the last.
    arm = [i for i, n in enumerate(names) if n not in drawn]
    actions = [f"a{i}" for i in range(env.action_space.shape[0])]
    rec = rr.RecordingStream("rfsr", make_default=False)
    rec.save(str(out))
    summaries = []
    for k in range(episodes):
        root = "world" if episodes == 1 else f"episode_{k}/world"
        series = "" if episodes == 1 else f"episode_{k}/"
        _log_geometry(rr, rec, root, shapes)
        rec.log(f"{root}/tool", rr.TransformAxes3D(0.1), static=True)
        rec.log(f"{root}/target", rr.TransformAxes3D(0.1), static=True)
        boxes = inner.client_boxes()
        if boxes is not None:
            # The client's bus and panels, in its frame (its pose per step).
            rec.log(
                f"{root}/client_body/shape",
                rr.Boxes3D(centers=[c for c, _ in boxes], half_sizes=[h for _, h in boxes], fill_mode="solid"),
                static=True,
            )
        obs, _ = env.reset()
        info: dict[str, Any] = {}
        step = 0
        held = False
        while True:
            rec.set_time("step", sequence=step)
            rec.set_time("time", duration=step * inner.dt)
            poses = inner.link_poses()
            for i, n in enumerate(names):
                rec.log(f"{root}/links/{n}", _transform(rr, poses[i]))
            rec.log(f"{root}/arm", rr.LineStrips3D([poses[arm, :3]], radii=0.02))
            rec.log(f"{root}/tool", _transform(rr, inner.tool_pose()))
            rec.log(f"{root}/target", _transform(rr, inner.target_pose()))
            centre = inner.client_centre()
            if centre is not None:
                rec.log(f"{root}/client", rr.Points3D([centre], radii=0.03))
            frame = inner.client_frame()
            if frame is not None:
                rec.log(f"{root}/client_body", _transform(rr, np.asarray(frame)))
            if step > 0:
                rec.log(f"{series}errors/position", rr.Scalars(info["e_p"]))
                rec.log(f"{series}errors/orientation", rr.Scalars(info["e_ee"]))
                rec.log(f"{series}errors/base_attitude", rr.Scalars(info["e_b"]))
                rec.log(f"{series}errors/shield", rr.Scalars(info["shield"]))
                if "grasp_held" in info:
                    _log_grasp(rr, rec, series, info, step, held)
                    held = held or bool(info["grasp_held"])
            if info.get("done"):
                break
            a = policy(obs)
            for name, x in zip(actions, a):
                rec.log(f"{series}commands/{name}", rr.Scalars(float(x)))
            obs, _, terminated, truncated, info = env.step(a)
            info = {**info, "done": terminated or truncated}
            step += 1
        summaries.append(
            {"steps": step, "success": bool(info["is_success"]), "e_p": info["e_p"], "e_b": info["e_b"]}
        )
    rec.flush()
    return summaries


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rfsr.replay", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", required=True, help="a checkpoint file or a shipped policy's name")
    p.add_argument("--config", required=True, help="a config file or a shipped config's name")
    p.add_argument("--out", required=True, type=Path, help="the .rrd recording to write")
    p.add_argument("--seed", type=int, default=0, help="environment seed of the first episode")
    p.add_argument("--episodes", type=int, default=1)
    a = p.parse_args(argv)
    try:
        rr_ok = _rerun()
    except ImportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    del rr_ok
    if not a.out.parent.is_dir():
        print(f"error: unable to write {a.out}: no folder {a.out.parent}", file=sys.stderr)
        return 2
    try:
        summaries = record(rfsr.Policy.load(a.policy), a.config, a.out, a.seed, a.episodes)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for k, s in enumerate(summaries):
        print(f"episode {k}: {s['steps']} steps, success {s['success']}, e_p {s['e_p']:.4f} m, e_b {s['e_b']:.4f} rad")
    print(f"wrote {a.out} (open it with: rerun {a.out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
