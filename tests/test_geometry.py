"""Geometry properties, checked against closed forms and scipy's Rotation."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from emse3_cli.geometry import SE3, convert_cov, exp_at, log_at, weighted_mean
from emse3_cli.geometry import quaternion as Q

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)


def _unit(v, angle):
    n = np.linalg.norm(v)
    return (v / n if n > 1e-6 else np.array([1.0, 0, 0])) * angle


angles = st.one_of(st.floats(0.0, 1e-7), st.floats(1e-7, 1.0), st.floats(np.pi - 1e-6, np.pi - 1e-9),
                   st.floats(0.0, np.pi - 1e-9))


@settings(max_examples=200, deadline=None)
@given(vec3, angles)
def test_exp_log_round_trip(v, angle):
    u = _unit(v, angle / 2)  # half-angle vector, |u| < pi/2
    q = Q.qexp(u)
    assert np.isclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(Q.qlog(q), u, atol=1e-9)
    # the rotation angle of exp(u) is 2|u|
    assert np.isclose(Q.q_angle(q), 2 * np.linalg.norm(u), atol=1e-7)


@settings(max_examples=100, deadline=None)
@given(vec3, st.floats(1e-9, 1e-6))
def test_near_identity_keeps_precision(v, angle):
    u = _unit(v, angle)
    np.testing.assert_allclose(Q.qlog(Q.qexp(u)), u, rtol=1e-9, atol=1e-20)


@settings(max_examples=100, deadline=None)
@given(vec3, angles, vec3)
def test_antipodal_quaternions_are_one_rotation(v, angle, t):
    q = Q.qexp(_unit(v, angle / 2))
    A = SE3(q, t)
    B = SE3(-q, t)
    np.testing.assert_allclose(A.matrix(), B.matrix(), atol=1e-12)
    assert A.quat_wxyz[0] >= 0 and B.quat_wxyz[0] >= 0
    np.testing.assert_allclose(log_at(A, B), np.r_[t, 0, 0, 0], atol=1e-9)


def test_quaternion_ops_match_scipy():
    rng = np.random.default_rng(0)
    R1 = Rotation.random(100, random_state=1)
    R2 = Rotation.random(100, random_state=2)
    q1 = np.roll(R1.as_quat(), 1, axis=1)  # scipy is (x, y, z, w)
    q2 = np.roll(R2.as_quat(), 1, axis=1)
    q12 = Q.qmul(q1, q2)
    np.testing.assert_allclose(Q.q_to_matrix(q12), (R1 * R2).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(Q.q_to_matrix(q1), R1.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(Q.q_to_rotvec(q1), R1.as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(Q.qcanon(Q.matrix_to_q(R1.as_matrix())), Q.qcanon(q1), atol=1e-9)
    p = rng.normal(size=(100, 3))
    np.testing.assert_allclose(Q.qrotate(q1, p), R1.apply(p), atol=1e-12)
    np.testing.assert_allclose(Q.left_matrix(q1) @ q2[..., None], q12[..., None], atol=1e-12)
    np.testing.assert_allclose(Q.right_matrix(q2) @ q1[..., None], q12[..., None], atol=1e-12)


def test_se3_compose_inverse_apply_against_matrices():
    rng = np.random.default_rng(3)
    A = SE3.from_rotvec(rng.normal(size=(20, 3)), rng.normal(size=(20, 3)))
    B = SE3.from_rotvec(rng.normal(size=(20, 3)), rng.normal(size=(20, 3)))
    np.testing.assert_allclose((A @ B).matrix(), A.matrix() @ B.matrix(), atol=1e-12)
    np.testing.assert_allclose(A.inverse().matrix(), np.linalg.inv(A.matrix()), atol=1e-12)
    np.testing.assert_allclose((A @ A.inverse()).matrix(), np.broadcast_to(np.eye(4), (20, 4, 4)), atol=1e-12)
    p = rng.normal(size=(20, 7, 3))
    ph = np.concatenate([p, np.ones((20, 7, 1))], -1)
    np.testing.assert_allclose(A @ p, np.einsum("mij,mkj->mki", A.matrix(), ph)[..., :3], atol=1e-12)
    np.testing.assert_allclose(SE3.from_matrix(A.matrix()).matrix(), A.matrix(), atol=1e-12)


def test_se3_is_immutable_and_validates():
    t = np.zeros(3)
    T = SE3(np.array([1.0, 0, 0, 0]), t)
    with pytest.raises(ValueError):
        T.trans[0] = 1.0
    t[0] = 5.0  # the caller's array stays writable and is not shared
    assert T.trans[0] == 0.0
    with pytest.raises(ValueError):
        SE3(np.zeros((2, 4)), np.zeros((3, 3)))


@settings(max_examples=50, deadline=None)
@given(vec3, st.floats(0.0, 3.0), vec3)
def test_tangent_maps_round_trip(v, angle, t):
    rng = np.random.default_rng(0)
    M1 = SE3.from_rotvec(rng.normal(size=3), rng.normal(size=3))
    M2 = M1 @ SE3.from_rotvec(_unit(v, angle), t)
    m = log_at(M1, M2)
    np.testing.assert_allclose(exp_at(M1, m).matrix(), M2.matrix(), atol=1e-9)


def test_mean_of_identical_motions_is_that_motion():
    rng = np.random.default_rng(4)
    M = SE3.from_rotvec(rng.normal(size=3), rng.normal(size=3))
    stack = SE3(np.tile(M.quat_wxyz, (10, 1)), np.tile(M.trans, (10, 1)))
    mean, _ = weighted_mean(stack, rng.uniform(0.1, 1, 10), start=SE3.identity())
    np.testing.assert_allclose(mean.matrix(), M.matrix(), atol=1e-12)


def test_weighted_mean_fixed_point_and_scipy():
    rng = np.random.default_rng(5)
    base = Rotation.from_rotvec([0.3, -0.2, 0.5])
    R = base * Rotation.from_rotvec(rng.normal(0, 0.02, (200, 3)))
    q = np.roll(R.as_quat(), 1, axis=1)
    t = rng.normal(size=(200, 3))
    w = rng.uniform(0.2, 1.0, 200)
    mean, _ = weighted_mean(SE3(q, t), w)
    # fixed point of eq. 7-8: the weighted tangent mean at the mean is zero
    u = Q.qlog_at(mean.quat_wxyz, q)
    np.testing.assert_allclose(w @ u / w.sum(), 0.0, atol=1e-12)
    np.testing.assert_allclose(mean.trans, w @ t / w.sum(), atol=1e-12)
    # tight cluster: the intrinsic mean agrees with scipy's chordal mean to O(spread^3)
    ref = R.mean(weights=w)
    assert (ref.inv() * Rotation.from_matrix(mean.rotation)).magnitude() < 1e-5


def test_covariance_conversion_monte_carlo():
    rng = np.random.default_rng(6)
    M = SE3.from_rotvec(np.array([0.2, -0.4, 0.1]), np.array([1.0, 2.0, 3.0]))
    A = rng.normal(size=(6, 6)) * 1e-3
    cov = A @ A.T
    m = rng.multivariate_normal(np.zeros(6), cov, 20000)
    samples = exp_at(M, np.c_[M.trans + m[:, :3], m[:, 3:]])
    dphi = Rotation.from_matrix(samples.rotation @ M.rotation.T).as_rotvec()
    emp = np.cov(np.c_[samples.trans - M.trans, dphi].T)
    conv = convert_cov(cov, M.quat_wxyz, "half_angle_right", "rotvec_left")
    np.testing.assert_allclose(emp, conv, atol=0.05 * np.abs(conv).max())
    back = convert_cov(conv, M.quat_wxyz, "rotvec_left", "half_angle_right")
    np.testing.assert_allclose(back, cov, atol=1e-15)
    with pytest.raises(ValueError):
        convert_cov(cov, M.quat_wxyz, "euler", "rotvec_left")


def test_inv3_matches_lapack_on_stereo_like_covariances():
    """The closed-form 3x3 SPD inverse against the exact inverse ``Q diag(1/σ²) Q^T`` and LAPACK's
    (np.linalg.inv), on covariances shaped like stereo landmarks': thin across the ray, up to 1e4x
    longer along it (condition ~1e8), where the adjugate formula erred by 6e-3."""
    from emse3_cli.geometry.covariance import inv3
    rng = np.random.default_rng(7)
    n = 500
    ray = rng.normal(size=(n, 3))
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    Qm, _ = np.linalg.qr(np.concatenate([ray[..., None], rng.normal(size=(n, 3, 2))], -1))
    sig = np.stack([10.0 ** rng.uniform(-3, 1, n), np.full(n, 1e-3), np.full(n, 2e-3)], -1)
    C = Qm @ (sig[..., None] ** 2 * np.swapaxes(Qm, -1, -2))
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    exact = Qm @ (sig[..., None] ** -2 * np.swapaxes(Qm, -1, -2))
    got, ref = inv3(C), np.linalg.inv(C)
    for m in (got, ref):
        rel = np.abs(m - exact).max(axis=(1, 2)) / np.abs(exact).max(axis=(1, 2))
        assert rel.max() < 1e-7
    np.testing.assert_allclose(got @ C, np.broadcast_to(np.eye(3), C.shape), atol=1e-6)
    assert np.array_equal(got, np.swapaxes(got, -1, -2))


def test_cross3_is_numpys_cross_bit_for_bit_under_broadcasting():
    from emse3_cli.geometry.quaternion import cross3
    rng = np.random.default_rng(7)
    for sa, sb in (((3,), (3,)), ((50, 3), (3,)), ((40, 3, 3), (40, 1, 3)), ((4, 1, 3), (4, 6, 3))):
        a, b = rng.normal(size=sa), rng.normal(size=sb)
        assert np.array_equal(cross3(a, b), np.cross(a, b))
    e = np.eye(3)
    assert np.array_equal(cross3(e[0], e[1]), e[2])       # x cross y = z
