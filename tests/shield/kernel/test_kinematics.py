"""The compiled forward kinematics of the palm's chain (shield/kernel/kinematics.py) against MuJoCo's."""

import numpy as np
import pytest

from shield.config import ShieldConfig
from shield.kernel.kinematics import chain_fk

pytestmark = pytest.mark.mujoco


def test_chain_fk_matches_mujoco(relocate_env) -> None:  # type: ignore[no-untyped-def]
    """The compiled forward kinematics of the palm's chain equals mj_kinematics at random configurations, and
    its Jacobian equals mj_jacSite's columns of the chain's joints there."""
    import mujoco

    from service.task.shielded import ShieldedEnv

    env = relocate_env
    shielded = ShieldedEnv(env, ShieldConfig(enabled=True, joints="chain"))
    cs = shielded.face.compiled
    assert cs is not None
    kc = cs.constants
    m, d = env.model, mujoco.MjData(env.model)
    qadr = kc.fk_qposadr
    nfk = len(qadr)
    palm_site = shielded.action_map.site_id
    rng = np.random.default_rng(0)
    out, jac, anchors, none = np.empty(3), np.empty((3, nfk)), np.empty((3, nfk)), np.empty((3, 0))
    jac_full = np.zeros((3, m.nv))
    dofs = [int(m.jnt_dofadr[np.flatnonzero(m.jnt_qposadr == a)[0]]) for a in qadr]
    for _ in range(50):
        d.qpos[:] = m.qpos0
        lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
        jnts = [int(np.flatnonzero(m.jnt_qposadr == a)[0]) for a in qadr]
        d.qpos[qadr] = rng.uniform(lo[jnts] - 0.3, hi[jnts] + 0.3)  # beyond the ranges too: FK does not clip
        mujoco.mj_kinematics(m, d)
        chain_fk(d.qpos[qadr].copy(), kc, out, none, anchors)
        assert np.allclose(out, d.site_xpos[palm_site], atol=1e-12)
        chain_fk(d.qpos[qadr].copy(), kc, out, jac, anchors)
        assert np.allclose(out, d.site_xpos[palm_site], atol=1e-12)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jac_full, None, palm_site)
        assert np.allclose(jac, jac_full[:, dofs], atol=1e-12)
        assert np.abs(jac[:, 3:]).max() > 0.05  # the hinges' columns are not trivially zero
