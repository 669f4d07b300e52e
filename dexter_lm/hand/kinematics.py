"""Batched differentiable forward kinematics of the hand (pytorch-kinematics).

The chain is rooted at ``rh_palm``; the root pose of a grasp is applied here, because
pytorch-kinematics refuses a body with a six-DoF root ("composite joint").
"""

from __future__ import annotations

import torch

from dexter_lm.hand.mjcf import HandModelOptions, build_hand_xml, gymnasium_hand_assets
from dexter_lm.hand.names import JOINTS, LINKS


def _patch_joint_type_map() -> None:
    # Under MuJoCo >= 3.3 the joint type arrives as a numpy int, which does not hash to the
    # mjtJoint enum keys pytorch-kinematics uses (KeyError: np.int32(3)); add int keys.
    import mujoco
    from pytorch_kinematics import mjcf

    # mjtJoint is an IntEnum there, which numpy ints do not compare equal to: plain int keys.
    patched = {int(key): value for key, value in mjcf.JOINT_TYPE_MAP.items()}
    patched.setdefault(int(mujoco.mjtJoint.mjJNT_HINGE), "revolute")
    mjcf.JOINT_TYPE_MAP = patched


def quat_to_matrix_torch(quat: torch.Tensor) -> torch.Tensor:
    """(..., 4) wxyz → (..., 3, 3); the quaternion is normalised first."""
    q = quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


class HandKinematics:
    """``forward(qpos (B, 29)) → {link: (B, 4, 4)}`` link poses in the object frame."""

    def __init__(
        self,
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
        options: HandModelOptions = HandModelOptions(),
    ) -> None:
        import pytorch_kinematics as pk

        _patch_joint_type_map()
        xml = build_hand_xml(options)
        meshdir = gymnasium_hand_assets() / "stls" / "hand"
        # pytorch-kinematics compiles from a string: mesh files travel as assets by name
        assets = {p.name: p.read_bytes() for p in meshdir.glob("*.stl")}
        xml = xml.replace(f'meshdir="{meshdir}"', "")
        self.chain = pk.build_chain_from_mjcf(xml, body="rh_palm", assets=assets).to(
            dtype=dtype, device=device
        )
        names = self.chain.get_joint_parameter_names()
        if tuple(names) != JOINTS:
            raise RuntimeError(f"kinematic chain joint order {names} differs from {JOINTS}")
        self.dtype, self.device = dtype, torch.device(device)

    def _root_and_local(self, qpos: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """(B, 4, 4) palm poses in the object frame and the chain's link poses in the palm's."""
        qpos = torch.as_tensor(qpos, dtype=self.dtype, device=self.device)
        if qpos.ndim != 2 or qpos.shape[1] != 7 + len(JOINTS):
            raise ValueError(f"qpos: expected shape (B, 29), got {tuple(qpos.shape)}")
        root = torch.eye(4, dtype=self.dtype, device=self.device).repeat(len(qpos), 1, 1)
        root[:, :3, :3] = quat_to_matrix_torch(qpos[:, 3:7])
        root[:, :3, 3] = qpos[:, :3]
        return root, self.chain.forward_kinematics(qpos[:, 7:], frame_indices=None)

    def forward(
        self, qpos: torch.Tensor, links: tuple[str, ...] = LINKS
    ) -> dict[str, torch.Tensor]:
        root, local = self._root_and_local(qpos)
        return {link: root @ local[link].get_matrix() for link in links}

    __call__ = forward

    def forward_stacked(self, qpos: torch.Tensor, links: tuple[str, ...] = LINKS) -> torch.Tensor:
        """As :meth:`forward`, as one (B, len(links), 4, 4) tensor: one root product for all
        links, which matters in loops of small batches (the cloud fit's hundreds of steps)."""
        root, local = self._root_and_local(qpos)
        return root[:, None] @ torch.stack([local[link].get_matrix() for link in links], dim=1)
