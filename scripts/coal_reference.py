"""Writes tests/data/collision_coal.json: the signed distance of every pair of
collision objects of assets/rfsr.urdf and assets/panda.urdf, from Pinocchio's
geometry model and coal (hpp-fcl), on seeded random configurations; the
reference tests/it/collision.rs checks rfsr's distances against.

    python3 -m venv /tmp/pin && /tmp/pin/bin/pip install pin numpy
    /tmp/pin/bin/python scripts/coal_reference.py

Pinocchio names the k-th <collision> of a link "<link>_<k>", as rfsr does.
Joint angles are written by joint name (a continuous joint is one angle in
rfsr and (cos, sin) in Pinocchio); the base pose is position and quaternion
(x, y, z, w) in both. Signed distances in m (negative: penetration depth),
coal's GJK run to 1e-12; for penetrating pairs also the depth from the
shapes' support functions (see `depths`), since coal's EPA is unreliable on
deep cylinder pairs (null where it did not converge).
"""

import itertools
import json
import pathlib

import coal
import numpy as np
import pinocchio as pin

root = pathlib.Path(__file__).resolve().parent.parent
rng = np.random.default_rng(40)
# Unit directions for the penetration check below.
directions = np.random.default_rng(41).normal(size=(200_000, 3))
directions /= np.linalg.norm(directions, axis=1)[:, None]


def support(obj, placement, dirs):
    """The support function h(d) = max over the shape of d . x, world frame."""
    g, rot, c = obj.geometry, placement.rotation, placement.translation
    local = dirs @ rot
    if isinstance(g, coal.Cylinder):
        return dirs @ c + g.radius * np.linalg.norm(local[:, :2], axis=1) + g.halfLength * np.abs(local[:, 2])
    if isinstance(g, coal.Box):
        return dirs @ c + np.abs(local) @ g.halfSide
    if isinstance(g, coal.Sphere):
        return dirs @ c + g.radius
    raise TypeError(type(g))


def smallest_overlap(oa, ma, ob, mb):
    """min over unit d of h_a(d) + h_b(-d): sampled, then refined around the
    best direction with shrinking perturbations (the function has kinks at
    face normals, so a gradient would not do)."""
    f = lambda dirs: support(oa, ma, dirs) + support(ob, mb, -dirs)
    values = f(directions)
    best, value = directions[values.argmin()], values.min()
    local = np.random.default_rng(42)
    for scale in np.geomspace(3e-2, 1e-9, 60):
        trial = best + scale * local.normal(size=(2000, 3))
        trial /= np.linalg.norm(trial, axis=1)[:, None]
        v = f(trial)
        if v.min() < value:
            best, value = trial[v.argmin()], v.min()
    return float(value)


robots = []
for urdf in ["assets/rfsr.urdf", "assets/panda.urdf"]:
    path = str(root / urdf)
    model = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer())
    geom = pin.buildGeomFromUrdf(model, path, pin.GeometryType.COLLISION)
    data, gdata = model.createData(), pin.GeometryData(geom)
    names = [model.names[j] for j in range(2, model.njoints)]
    objects = [o.name for o in geom.geometryObjects]
    cases = []
    for trial in range(30):
        q = pin.neutral(model)
        q[:3] = rng.uniform(-1, 1, 3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        angle = {}
        for j in range(2, model.njoints):
            joint = model.joints[j]
            angle[model.names[j]] = a = float(rng.uniform(-np.pi, np.pi))
            if joint.nq == 2:  # a continuous joint: (cos, sin) in Pinocchio
                q[joint.idx_q : joint.idx_q + 2] = [np.cos(a), np.sin(a)]
            else:
                q[joint.idx_q] = a
        pin.updateGeometryPlacements(model, data, geom, gdata, q)
        distances, depths = {}, {}
        for a, b in itertools.combinations(range(len(objects)), 2):
            request, result = coal.DistanceRequest(), coal.DistanceResult()
            request.enable_signed_distance = True
            # Tighter than coal's defaults (1e-6, 128 iterations), so that
            # the reference is closer than the tolerance it is checked to.
            request.gjk_tolerance, request.epa_tolerance = 1e-12, 1e-9
            request.gjk_max_iterations = request.epa_max_iterations = 1000
            coal.distance(
                geom.geometryObjects[a].geometry, gdata.oMg[a],
                geom.geometryObjects[b].geometry, gdata.oMg[b],
                request, result,
            )
            d = float(result.min_distance)
            # EPA that did not converge reports -DBL_MAX: left out (null).
            distances[f"{objects[a]}|{objects[b]}"] = d if abs(d) < 1e3 else None
            if d < 0:
                # The penetration depth is the smallest overlap of the two
                # shapes' extents over all directions, min_d h_a(d) + h_b(-d),
                # an upper bound on it wherever the search stops; coal's EPA
                # is off on some deep cylinder pairs, so this is the
                # reference for depth.
                depths[f"{objects[a]}|{objects[b]}"] = smallest_overlap(
                    geom.geometryObjects[a], gdata.oMg[a], geom.geometryObjects[b], gdata.oMg[b])
        cases.append({"q_base": q[:7].tolist(), "q": angle, "distances": distances, "depths": depths})
    robots.append({"robot": urdf, "joint_order": names, "cases": cases})
out = {
    "source": f"Pinocchio {pin.__version__}, coal {coal.__version__}, scripts/coal_reference.py",
    "robots": robots,
}
target = root / "tests/data/collision_coal.json"
target.write_text(json.dumps(out) + "\n")
print(f"wrote {sum(len(r['cases']) for r in robots)} configurations to {target}")
