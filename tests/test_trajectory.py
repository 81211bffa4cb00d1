"""Chaining and covariance propagation (emse3_cli.trajectory), checked against Monte-Carlo."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from emse3_cli.geometry import SE3
from emse3_cli.geometry.quaternion import rotvec_to_q, q_to_matrix, q_to_rotvec, matrix_to_q
from emse3_cli.trajectory import chain, chain_covariances, compose_cov


def _random_pose(rng, rot=0.5, trans=2.0):
    return SE3.from_rotvec(rng.uniform(-rot, rot, 3), rng.uniform(-trans, trans, 3)).matrix()


def _perturb(T, cov, rng, n):
    """n samples (n, 4, 4) of T perturbed in rotvec_left: (t + δt, Exp(δφ) R)."""
    e = rng.multivariate_normal(np.zeros(6), cov, size=n)
    R = q_to_matrix(rotvec_to_q(e[:, 3:])) @ T[:3, :3]
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = T[:3, 3] + e[:, :3]
    return out


def _errors(samples, T):
    """rotvec_left error vectors (n, 6) of samples around T."""
    dR = samples[:, :3, :3] @ T[:3, :3].T
    return np.concatenate([samples[:, :3, 3] - T[:3, 3], q_to_rotvec(matrix_to_q(dR))], 1)


def test_chain_identity_start_and_composition():
    rng = np.random.default_rng(1)
    M = np.stack([_random_pose(rng) for _ in range(5)])
    P = chain(M)
    np.testing.assert_allclose(P[0], np.eye(4))
    np.testing.assert_allclose(P[3], M[1] @ M[2] @ M[3], atol=1e-12)
    assert not np.shares_memory(P, M)


def test_compose_cov_monte_carlo():
    """The first-order pose covariance matches the sample covariance of composed samples."""
    rng = np.random.default_rng(7)
    T1, T2 = _random_pose(rng), _random_pose(rng)
    A = rng.normal(size=(6, 6)) * np.array([0.02] * 3 + [0.004] * 3)
    B = rng.normal(size=(6, 6)) * np.array([0.03] * 3 + [0.003] * 3)
    S1, S2 = A @ A.T, B @ B.T
    n = 200_000
    s1 = _perturb(T1, S1, rng, n)
    s2 = _perturb(T2, S2, rng, n)
    comp = s1 @ s2
    emp = np.cov(_errors(comp, T1 @ T2).T)
    pred = compose_cov(T1, S1, T2, S2)
    # relative agreement per element, scaled by the diagonal (correlation-like)
    d = np.sqrt(np.diag(pred))
    np.testing.assert_allclose(emp / np.outer(d, d), pred / np.outer(d, d), atol=0.03)
    # and NEES of the samples under the predicted covariance is 6 on average
    e = _errors(comp, T1 @ T2)
    nees = np.einsum("ni,ij,nj->n", e, np.linalg.inv(pred), e)
    assert abs(nees.mean() - 6.0) < 0.1


def test_compose_cov_matches_stated_jacobians():
    rng = np.random.default_rng(3)
    T1, T2 = _random_pose(rng), _random_pose(rng)
    S1 = np.diag(rng.uniform(0.01, 0.1, 6))
    S2 = np.diag(rng.uniform(0.01, 0.1, 6))
    R1 = T1[:3, :3]
    v = R1 @ T2[:3, 3]
    Jp = np.eye(6)
    Jp[:3, 3:] = -np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    Jr = np.zeros((6, 6))
    Jr[:3, :3] = Jr[3:, 3:] = R1
    np.testing.assert_allclose(compose_cov(T1, S1, T2, S2), Jp @ S1 @ Jp.T + Jr @ S2 @ Jr.T,
                               atol=1e-14)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(2, 12))
def test_chain_covariances_properties(seed, n):
    rng = np.random.default_rng(seed)
    M = np.stack([_random_pose(rng, 0.1, 1.0) for _ in range(n)])
    C = np.stack([np.diag(rng.uniform(1e-6, 1e-3, 6)) for _ in range(n)])
    tr = chain_covariances(M, C)
    np.testing.assert_allclose(tr.pose_covs[0], 0.0)
    np.testing.assert_allclose(tr.motion_covs[0], 0.0)
    np.testing.assert_allclose(tr.pose_covs[1], C[1], atol=1e-15)  # first pose = first motion
    rot_tr = np.trace(tr.pose_covs[:, 3:, 3:], axis1=1, axis2=2)
    assert np.all(np.diff(rot_tr) > 0)           # rotation uncertainty only grows (it adds up)
    for P in tr.pose_covs:
        np.testing.assert_allclose(P, P.T, atol=1e-15)
        assert np.linalg.eigvalsh(P).min() > -1e-15


def test_chain_covariances_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N,4,4\)"):
        chain_covariances(np.zeros((3, 4, 4)), np.zeros((2, 6, 6)))
