"""The paper's environment step in PyBullet, for the side-by-side figure of
python/benches/steps.py: the same robot (assets/rfsr.urdf, free base, no
gravity, dt 1/240 s), the 9 velocity motors (PyBullet's VELOCITY_CONTROL) set
from an action in [-1, 1] scaled as configs/paper.toml scales it (wheels 60
rad/s, arm joints 2 rad/s; torques up to the URDF's efforts), one stepSimulation, then what rfsr's step reads:
tool and base poses, the position, orientation and base errors, the 20-entry
observation and the scheduled reward's inputs. Timing only: not a reference
for the dynamics (docs/NOTES.md says how PyBullet and rfsr agree).

    pip install pybullet && python python/benches/pybullet_env.py [--seconds 3]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pybullet as p

URDF = Path(__file__).resolve().parents[2] / "assets" / "rfsr.urdf"
WHEELS = ["rw_x_joint", "rw_y_joint", "rw_z_joint"]
ARM = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
HOME = [0.0, -1.2, -2.4, -2.4, 0.0, 0.0]
TARGET = np.array([-0.25, 0.6, 1.25])


def angle(q):
    return 2 * np.arccos(min(1.0, abs(q[3])))


class PyBulletEnv:
    def __init__(self):
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, 0, physicsClientId=self.client)
        p.setTimeStep(1 / 240, physicsClientId=self.client)
        self.robot = p.loadURDF(str(URDF), [0, 0, 0.35], useFixedBase=False, physicsClientId=self.client)
        names = {p.getJointInfo(self.robot, j, physicsClientId=self.client)[1].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=self.client))}
        self.joints = [names[n] for n in WHEELS + ARM]
        self.tool = next(j for j in range(p.getNumJoints(self.robot, physicsClientId=self.client))
                         if p.getJointInfo(self.robot, j, physicsClientId=self.client)[12].decode() == "ee_link")
        self.scale = np.array([60.0] * 3 + [2.0] * 6)
        # Each motor's torque limit: the URDF's effort.
        self.forces = [p.getJointInfo(self.robot, j, physicsClientId=self.client)[10] for j in self.joints]
        for j, a in zip(self.joints[3:], HOME):
            p.resetJointState(self.robot, j, a, physicsClientId=self.client)

    def step(self, action):
        a = np.clip(action, -1, 1) * self.scale
        p.setJointMotorControlArray(self.robot, self.joints, p.VELOCITY_CONTROL, targetVelocities=a,
                                    forces=self.forces, physicsClientId=self.client)
        p.stepSimulation(physicsClientId=self.client)
        tool = p.getLinkState(self.robot, self.tool, computeLinkVelocity=0, physicsClientId=self.client)
        pos, base = p.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
        _, w = p.getBaseVelocity(self.robot, physicsClientId=self.client)
        states = p.getJointStates(self.robot, self.joints[3:], physicsClientId=self.client)
        e_p = np.linalg.norm(TARGET - np.asarray(tool[4]))
        e_ee = angle(tool[5])
        e_b = angle(base)
        obs = np.concatenate([base, w, [s[0] for s in states], tool[4], [e_p, e_ee, e_b]]).astype(np.float32)
        reward = -e_p - e_ee - e_b
        return obs, reward


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    env = PyBulletEnv()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(4096, 9))
    best = 0.0
    for _ in range(args.repeats):
        k, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < args.seconds:
            for _ in range(64):
                env.step(actions[k % 4096])
                k += 1
        best = max(best, k / (time.perf_counter() - t0))
    print(f"PyBullet env (one step a call) {best:>12,.0f} env steps/s")
    print(json.dumps({"PyBullet Env": best}))


if __name__ == "__main__":
    main()
