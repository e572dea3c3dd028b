"""rfsr from Python: the rotation-floating space robot's task as Gymnasium
environments, stepped by rfsr's Rust simulator, and its trained policies.

- ``rfsr.Env(config, seed=None, render_mode=None)``: one environment, a
  ``gymnasium.Env``. ``config`` is a shipped config's name (``rfsr.configs()``:
  ``"paper"``, ``"robust"``, ``"precision"``, ...) or the path of a TOML file
  (the keys of docs/CONFIG.md).
- ``rfsr.VecEnv(config, num_envs, seed=None, threads=1)``: a
  ``gymnasium.vector.VectorEnv`` stepping all environments in Rust in one call,
  the GIL released, with same-step autoreset.
- ``rfsr.Policy.load(path_or_name)``: a trained checkpoint (or a shipped
  policy: ``"paper"``, ``"robust"``, ``"precision"``, ``"shielded"``, ``"precision_wide"``,
  ``"shielded_hold"``, ``"panda"``, ``"tumbling"``, ``"capture"``, ``"uncertain"``,
  ``"tumbling_client"``, ``"capture_client"``, ``"panda_contact"``) as a
  callable from observations to actions.

Registered ids for ``gymnasium.make``: ``rfsr/Paper-v0``, ``rfsr/Robust-v0``,
``rfsr/Precision-v0``, ``rfsr/Shielded-v0`` (the robust starts with the
base-attitude safety layer, ``action.base_shield``), ``rfsr/PrecisionWide-v0``
(those starts at 1 cm / 0.02 rad, the final thresholds of its curriculum),
``rfsr/ShieldedHold-v0`` (the shielded config with each action held for 4
physics steps), ``rfsr/Panda-v0`` (that task with the second robot: four
reaction wheels in a pyramid and a 7-joint Franka Emika Panda arm),
``rfsr/Tumbling-v0`` (the target a fixture on a drifting, tumbling client,
held 0.5 s), ``rfsr/Capture-v0`` (the same at a grasp's 2 cm / 0.05 rad),
``rfsr/Uncertain-v0`` (the tumbling task on a robot drawn per episode around
its URDF, with noisy sensing and delayed commands), ``rfsr/TumblingClient-v0``
and ``rfsr/CaptureClient-v0`` (those tasks against the client's body, a 1 m
bus with 3 m of solar panels, with the robot's surfaces checked and kept
apart), ``rfsr/PandaContact-v0`` (the Panda robot's task with its surfaces
checked and kept apart), ``rfsr/Mission-v0`` (approach, grasp and bring the
captured stack to rest: configs/mission.toml).

Units: actions are in [-1, 1] (one rate target per reaction wheel, then per
arm joint: 3 + 6 for the UR5 robot, 4 + 7 for the Panda robot; scaled by
``action.wheel_speed`` / ``action.joint_speed``; ``env.action_space`` has the
robot's length); ``info["e_p"]`` is the
end-effector position error [m], ``info["e_ee"]`` its orientation error
[rad], ``info["e_b"]`` the base attitude error [rad]. One step is
``action.repeat`` physics steps of ``physics.dt`` seconds each, the action
held (1 x 1/240 s in the paper's config; 4 in ``precision_wide.toml``).
"""

from __future__ import annotations

import os
import secrets
from typing import Any, Optional, Union

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv as _GymVectorEnv

from . import _rfsr

__all__ = ["Env", "VecEnv", "Policy", "configs", "policies"]

PathLike = Union[str, "os.PathLike[str]"]


def configs() -> list[str]:
    """Names of the configs shipped in the package (the repository's configs/)."""
    return list(_rfsr.configs())


def policies() -> list[str]:
    """Names of the policies shipped in the package (assets/policies/)."""
    return list(_rfsr.policies())


def _config_arg(config: PathLike) -> str:
    return str(config.__fspath__() if hasattr(config, "__fspath__") else config)


def _seed_arg(seed: Optional[int]) -> int:
    if seed is None:
        return secrets.randbits(63)
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return seed


def _no_options(options: Optional[dict[str, Any]]) -> None:
    if options:
        raise ValueError(f"rfsr environments take no reset options, got {sorted(options)}")


def _action_space(shape: tuple[int, ...]) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)


def _observation_space(shape: tuple[int, ...]) -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)


def _info(e_p: Any, e_ee: Any, e_b: Any, success: Any, shield: Any) -> dict[str, Any]:
    """A step's ``info``: the three errors, success, the safety layer's change."""
    return {"e_p": e_p, "e_ee": e_ee, "e_b": e_b, "is_success": success, "shield": shield}


_GROUPS = ("d_arm_base", "d_arm_self", "d_client")


def _contact_info(info: dict[str, Any], depth: Any, smallest: Any) -> None:
    """Adds the step's contact (``contact.check``): the deepest penetration
    ``contact_depth`` [m] (0: none) and the smallest distance of each pair
    group [m] (``d_arm_base``, ``d_arm_self``, ``d_client``)."""
    info["contact_depth"] = depth
    for k, name in enumerate(_GROUPS):
        info[name] = smallest[..., k] if isinstance(smallest, np.ndarray) else smallest[k]


class Env(gymnasium.Env):
    """One rfsr environment (see the module's doc for the arguments).

    ``step`` returns ``(obs, reward, terminated, truncated, info)``;
    *terminated*: the goal reached (``info["is_success"]``) or the base past
    ``task.base_limit``; *truncated*: ``task.max_steps`` reached. ``info`` has
    ``e_p``, ``e_ee``, ``e_b``, ``is_success`` (also as ``success``) and
    ``shield``: how much the base-attitude safety layer (``action.base_shield``,
    on in ``"shielded"``) changed the command (L1, action units; 0 when it
    passed or is off). With ``contact.check``: ``contact_depth``, the step's
    deepest penetration [m] (0: none), ``contact_pair``, the names of its two
    colliders (``None`` when nothing touched), and ``d_arm_base``,
    ``d_arm_self``, ``d_client``, the smallest distance of each pair group [m]
    (at least ``contact.cutoff`` where none is closer). With ``[grasp]``
    (``"mission"``): ``grasp_held`` (the client joined to the tool),
    ``grasp_failure`` (``"misaligned"``, ``"too_fast"``, ``"spinning"``,
    ``"wheel_limit"``, ``"effort_limit"``; ``None`` while none),
    ``stack_rate``, the fastest body's angular rate but the wheels' [rad/s],
    and ``wheel_margin``, the wheels' smallest speed margin.

    Seeding: ``Env(config, seed=s)`` and ``reset(seed=s)`` start the episodes
    of ``sim-worker replay --seed s`` (the same observations and rewards, bit
    for bit); ``reset()`` without a seed goes on to the stream's next episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 240}

    def __init__(
        self,
        config: PathLike = "paper",
        seed: Optional[int] = None,
        render_mode: Optional[str] = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self._env = _rfsr.Env(_config_arg(config), _seed_arg(seed))
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._env.dt)}
        self.observation_space = _observation_space((self._env.obs_dim,))
        self.action_space = _action_space((self._env.action_dim,))

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        _no_options(options)
        obs = self._env.reset(None if seed is None else _seed_arg(seed))
        return obs, {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.ascontiguousarray(action, dtype=np.float32)
        obs, reward, terminated, truncated, e_p, e_ee, e_b, success, shield = self._env.step(a)
        info = _info(e_p, e_ee, e_b, success, shield)
        info["success"] = success
        contact = self._env.contact()
        if contact is not None:
            depth, smallest, pair = contact
            _contact_info(info, depth, smallest)
            info["contact_pair"] = pair
        grasp = self._env.grasp()
        if grasp is not None:
            info["grasp_held"], info["grasp_failure"], info["stack_rate"], info["wheel_margin"] = grasp
        return obs, reward, terminated, truncated, info

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode != "rgb_array":
            return None
        return self._env.render()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The configuration ``q`` and velocity ``v`` (docs/DESIGN.md §3: order and units)."""
        return self._env.state()

    @property
    def steps(self) -> int:
        """Steps taken in the current episode."""
        return self._env.steps

    @property
    def config_toml(self) -> str:
        """The merged config as TOML."""
        return self._env.config_toml()


class VecEnv(_GymVectorEnv):
    """``num_envs`` rfsr environments stepped in Rust in one call.

    Environment ``i`` is seeded ``seed + i`` (as Gymnasium's own vector
    environments seed theirs), so ``VecEnv(c, n, seed=s)`` steps exactly what
    ``Env(c, seed=s + i)`` for ``i < n`` would. Autoreset mode: ``SAME_STEP``
    (an ended episode resets within the step; its last observation is in
    ``info["final_obs"]``, its errors in ``info["final_info"]``, each with the
    ``_``-prefixed mask). ``info`` carries ``e_p``, ``e_ee``, ``e_b``,
    ``is_success`` and ``shield`` arrays (the step's values, before any reset),
    and with ``contact.check`` the ``contact_depth`` and ``d_*`` arrays (see
    ``Env``). Rewards are
    float64. ``threads`` > 1 splits the batch over that many threads (results
    do not depend on it).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        config: PathLike = "paper",
        num_envs: int = 1,
        seed: Optional[int] = None,
        threads: int = 1,
    ) -> None:
        self._vec = _rfsr.VecEnv(_config_arg(config), int(num_envs), _seed_arg(seed), int(threads))
        self.num_envs = self._vec.num_envs
        d = self._vec.obs_dim
        self.single_observation_space = _observation_space((d,))
        a = self._vec.action_dim
        self.single_action_space = _action_space((a,))
        self.observation_space = _observation_space((self.num_envs, d))
        self.action_space = _action_space((self.num_envs, a))
        self.render_mode = None

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError("VecEnv.reset takes one int seed (environment i gets seed + i)")
        super().reset(seed=seed)
        _no_options(options)
        obs = self._vec.reset(None if seed is None else _seed_arg(seed))
        return obs, {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.ascontiguousarray(actions, dtype=np.float32)
        obs, rewards, terminated, truncated, e_p, e_ee, e_b, success, shield, final_obs = self._vec.step(
            a
        )
        infos = _info(e_p, e_ee, e_b, success, shield)
        contact = self._vec.contact()
        if contact is not None:
            _contact_info(infos, *contact)
        if final_obs is not None:
            for i in np.flatnonzero(terminated | truncated):
                final = _info(e_p[i], e_ee[i], e_b[i], success[i], shield[i])
                if contact is not None:
                    _contact_info(final, contact[0][i], contact[1][i])
                infos = self._add_info(infos, {"final_obs": final_obs[i], "final_info": final}, int(i))
        return obs, rewards, terminated, truncated, infos

    @property
    def threads(self) -> int:
        """Threads that step the batch."""
        return self._vec.threads

    @property
    def config_toml(self) -> str:
        """The merged config as TOML."""
        return self._vec.config_toml()


class Policy:
    """A trained policy (``Policy.load``): ``policy(obs)`` gives the actions of
    observations ``(obs_dim,)`` -> ``(action_dim,)`` or ``(n, obs_dim)`` ->
    ``(n, action_dim)`` (9 for the UR5 robot: 3 wheels, 6 arm joints).

    Deterministic (default): the Gaussian's mean clamped to [-1, 1], exactly
    what ``learner eval`` applies. ``deterministic=False`` samples
    ``mean + exp(log_std) * N(0, 1)`` with ``rng`` (a ``numpy.random.Generator``),
    clamped to [-1, 1].
    """

    def __init__(self, inner: Any) -> None:
        self._policy = inner

    @classmethod
    def load(cls, path: PathLike) -> "Policy":
        """A checkpoint file (``checkpoint.json``, ``best.json``, ``learner
        export``'s output) or a shipped policy's name (``rfsr.policies()``)."""
        return cls(_rfsr.Policy.load(_config_arg(path)))

    @property
    def obs_dim(self) -> int:
        return self._policy.obs_dim

    @property
    def action_dim(self) -> int:
        return self._policy.action_dim

    @property
    def log_std(self) -> np.ndarray:
        return self._policy.log_std

    def __call__(
        self,
        obs: Any,
        deterministic: bool = True,
        rng: Optional[np.random.Generator] = None,
    ) -> np.ndarray:
        o = np.ascontiguousarray(obs, dtype=np.float32)
        mean = self._policy.mean(o)
        if not deterministic:
            rng = rng if rng is not None else np.random.default_rng()
            mean = np.clip(
                mean + np.exp(self.log_std) * rng.standard_normal(mean.shape, dtype=np.float32),
                -1.0,
                1.0,
            ).astype(np.float32)
        return mean[0] if o.ndim == 1 else mean

    def to_onnx(self, path: PathLike, config: Optional[PathLike] = None) -> None:
        """Writes the deterministic policy as one ONNX graph (opset 17,
        float32; input ``obs`` ``(batch, obs_dim)``, output ``action``
        ``(batch, action_dim)``; the observation layout in its metadata), as
        ``learner export --format onnx`` does. ``config``: the config it was
        trained with (a shipped name or a TOML file); a shipped policy's own
        by default."""
        self._policy.to_onnx(
            _config_arg(path), None if config is None else _config_arg(config)
        )

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """stable-baselines3's ``predict`` signature: ``(actions, None)``."""
        return self(obs, deterministic=deterministic), None


_IDS = {
    "rfsr/Paper-v0": "paper",
    "rfsr/Robust-v0": "robust",
    "rfsr/Precision-v0": "precision",
    "rfsr/Shielded-v0": "shielded",
    "rfsr/PrecisionWide-v0": "precision_wide",
    "rfsr/ShieldedHold-v0": "shielded_hold",
    "rfsr/Panda-v0": "panda",
    "rfsr/Tumbling-v0": "tumbling",
    "rfsr/Capture-v0": "capture",
    "rfsr/Uncertain-v0": "uncertain",
    "rfsr/TumblingClient-v0": "tumbling_client",
    "rfsr/CaptureClient-v0": "capture_client",
    "rfsr/PandaContact-v0": "panda_contact",
    "rfsr/Mission-v0": "mission",
}

for _id, _name in _IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="rfsr:Env",
            kwargs={"config": _name},
            vector_entry_point="rfsr:VecEnv",
        )
