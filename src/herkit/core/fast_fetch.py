"""A faster observation path for gymnasium-robotics' Fetch envs, as a wrapper.

gymnasium-robotics computes each Fetch observation by looking up every robot
joint and site *by name* (``mj_name2id`` per joint per step): about a quarter
of a Push step. This wrapper resolves those names to indices once and installs
an equivalent ``generate_mujoco_observations`` on the wrapped env instance,
doing the same arithmetic in the same order on the same MuJoCo data, so the
observations are bitwise equal to the env's own (tested at every step of
random episodes on all four tasks). The env itself is not modified or copied:
its class, physics, rewards and goals are untouched, and envs that do not look
like gymnasium-robotics' MuJoCo Fetch envs are left as they are.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np


def _joint_slices(model: Any, names: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """qpos / qvel indices of 1-dof joints, in order; None if any joint has more dofs."""
    qpos, qvel = [], []
    for name in names:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid == -1 or model.jnt_type[jid] not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            return None
        qpos.append(model.jnt_qposadr[jid])
        qvel.append(model.jnt_dofadr[jid])
    return np.asarray(qpos, np.int64), np.asarray(qvel, np.int64)


def supports(env: gym.Env[Any, Any]) -> bool:
    raw = env.unwrapped
    return all(hasattr(raw, a) for a in ("generate_mujoco_observations", "_model_names", "model", "data", "has_object"))


class FastFetchObservations(gym.Wrapper[Any, Any, Any, Any]):
    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        raw = env.unwrapped
        self.active = False
        if not supports(env):
            return
        model = raw.model  # type: ignore[attr-defined]
        names = [n for n in raw._model_names.joint_names if n.startswith("robot")]  # type: ignore[attr-defined]
        slices = _joint_slices(model, names)
        grip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "object0")
        if slices is None or grip == -1 or (raw.has_object and obj == -1):  # type: ignore[attr-defined]
            return
        self._qpos_idx, self._qvel_idx = slices
        self._grip, self._obj = grip, obj
        from gymnasium_robotics.utils import rotations

        self._mat2euler = rotations.mat2euler
        # An instance attribute shadows the class's method; _get_obs calls it through self.
        raw.generate_mujoco_observations = self._observations  # type: ignore[attr-defined]
        self.active = True

    def _observations(self) -> tuple[np.ndarray, ...]:
        raw = self.env.unwrapped
        model, data = raw.model, raw.data  # type: ignore[attr-defined]
        dt = raw.n_substeps * model.opt.timestep  # type: ignore[attr-defined]
        grip_pos = data.site_xpos[self._grip]
        jacp = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jacp, None, self._grip)
        grip_velp = jacp @ data.qvel * dt
        robot_qpos = data.qpos[self._qpos_idx]
        robot_qvel = data.qvel[self._qvel_idx]
        if raw.has_object:  # type: ignore[attr-defined]
            object_pos = data.site_xpos[self._obj]
            object_rot = self._mat2euler(data.site_xmat[self._obj].reshape(3, 3))
            jacp_o, jacr_o = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jacp_o, None, self._obj)
            mujoco.mj_jacSite(model, data, None, jacr_o, self._obj)
            object_velp = jacp_o @ data.qvel * dt
            object_velr = jacr_o @ data.qvel * dt
            object_rel_pos = object_pos - grip_pos
            object_velp -= grip_velp
        else:
            object_pos = object_rot = object_velp = object_velr = object_rel_pos = np.zeros(0)
        gripper_state = robot_qpos[-2:]
        gripper_vel = robot_qvel[-2:] * dt
        return (
            grip_pos,
            object_pos,
            object_rel_pos,
            gripper_state,
            object_rot,
            object_velp,
            object_velr,
            grip_velp,
            gripper_vel,
        )
