"""Parameters and assembly: Table 1, hand-written matrices, closed forms, validation."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from pipeline.dynamics import modal_analysis
from pipeline.model import (
    MODELS,
    ParameterError,
    TrainBatch,
    TrainParameters,
    assemble,
    model_of,
    rigid_joint_basis,
    solver_parts,
    system_matrices,
)


def test_paper_preset_matches_table1() -> None:
    p = TrainParameters.paper()
    assert p.n_cars == 16
    assert p.half_length == pytest.approx(np.full(16, 25 / (2 * 1.77)))
    assert p.mass == pytest.approx(2 * p.half_length)
    assert p.inertia == pytest.approx(2 * p.half_length * (0.25 + p.half_length**2 / 3))
    assert p.k_f == pytest.approx(1.0) and p.k_b == pytest.approx(1.0)
    assert p.k_eta == pytest.approx(np.full(15, 0.027762), rel=1e-4)
    assert p.k_alpha == pytest.approx(np.full(15, 27.127), rel=1e-4)
    assert p.chi == pytest.approx(1.4978, rel=1e-4)
    assert p.r_h == pytest.approx(1.24)
    assert p.mu == pytest.approx(0.0081135, rel=1e-4)
    assert (p.C_N, p.C_T, p.C_b, p.f_n, p.f_t, p.eps) == (0.00644, 0.01288, 0.157, 1.0, 0.8, 1.0)
    assert p.beta == 0.72 and p.drag_damping == 0.0


def test_leb_preset() -> None:
    p = TrainParameters.paper("LEB")
    assert np.all(p.inertia == 0.0)
    assert p.k_eta == pytest.approx(np.full(15, 1e15 / 353_000.0))
    assert p.rigid_joints  # exact constraint is the default (see README, LEB constraint)
    assert not TrainParameters.paper("LEB", rigid_joints=False).rigid_joints


def test_speed_conversion_independent() -> None:
    p = TrainParameters.paper()
    m0 = 151.6 * math.pi * 1.77**2
    speed = math.sqrt(353_000.0 * 1.77 / m0)
    assert p.u_to_ms(1.0) == pytest.approx(speed)
    assert p.u_to_kmh(9.0) == pytest.approx(9.0 * speed * 3.6)
    assert p.scales.ms_to_u(p.u_to_ms(3.3)) == pytest.approx(3.3)


def test_from_si_scaling() -> None:
    p = TrainParameters.from_si(n_cars=3, car_length=[20.0, 25.0, 30.0], k_f=[353_000.0, 0.0,
                                7.06e5], k_b=353_000.0, k_ref=353_000.0, c_f=1000.0,
                                c_alpha=5.0e4, C_D=0.1)
    a, k0, m0 = 1.77, 353_000.0, 151.6 * math.pi * 1.77**2
    assert p.half_length == pytest.approx(np.array([20, 25, 30]) / (2 * a))
    assert p.k_f == pytest.approx([1.0, 0.0, 2.0])
    assert p.c_f == pytest.approx(np.full(3, 1000.0 / math.sqrt(k0 * m0 * a)))
    assert p.c_alpha == pytest.approx(np.full(2, 5.0e4 / (a**2 * math.sqrt(k0 * m0 * a))))
    assert p.drag_damping == pytest.approx(0.1 * math.sqrt(m0 / (k0 * a)))


def _car_batch(n: int, **arrays: np.ndarray) -> TrainBatch:
    """A batch of one train with n cars from explicit arrays (n = 1 allowed: a single car)."""
    base = TrainParameters.paper(n_cars=2).replace(f_n=0.7, f_t=0.6, eps=0.3,
                                                   drag_damping=0.05)
    return TrainBatch(base, {k: np.asarray(v, dtype=float)[None, :] for k, v in arrays.items()})


def _hand_two_car(p: TrainParameters, u: float) -> tuple[np.ndarray, ...]:
    """docs/model.md written out entry by entry for N = 2, DOFs (y1, a1, y2, a2)."""
    l1, l2 = p.half_length
    m1, m2 = p.mass
    J1, J2 = p.inertia
    kf1, kf2 = p.k_f
    kb1, kb2 = p.k_b
    cf1, cf2 = p.c_f
    cb1, cb2 = p.c_b
    (ke,), (ka,), (ce,), (ca,) = p.k_eta, p.k_alpha, p.c_eta, p.c_alpha
    chi, mu, b, c = p.chi, p.mu, p.beta, p.drag_damping
    pi = math.pi
    M = np.diag([m1 + 2 * chi * mu * l1, J1 + 2 / 3 * chi * mu * l1**3,
                 m2 + 2 * chi * mu * l2, J2 + 2 / 3 * chi * mu * l2**3])

    def support(kf: float, kb: float, l: float) -> np.ndarray:
        off = b * l * (kb - kf)
        return np.array([[kf + kb, off], [off, b**2 * l**2 * (kf + kb)]])

    shear = np.array([[1, l1, -1, l2], [l1, l1**2, -l1, l1 * l2],
                      [-1, -l1, 1, -l2], [l2, l1 * l2, -l2, l2**2]])
    rot = np.array([[0, 0, 0, 0], [0, 1, 0, -1], [0, 0, 0, 0], [0, -1, 0, 1]], dtype=float)
    K = ke * shear + ka * rot
    C = ce * shear + ca * rot
    K[:2, :2] += support(kf1, kb1, l1)
    K[2:, 2:] += support(kf2, kb2, l2)
    C[:2, :2] += support(cf1, cb1, l1)
    C[2:, 2:] += support(cf2, cb2, l2)
    for j, l in ((0, l1), (2, l2)):
        C[j, j + 1] += 2 * chi * mu * u * l
        C[j + 1, j] -= 2 * chi * mu * u * l
        C[j, j] += 2 * mu * l / pi * (u * p.C_N + c)
        C[j + 1, j + 1] += 2 * mu * l**3 / (3 * pi) * (u * p.C_N + c)
        K[j, j + 1] += 2 * mu * u**2 * l / pi * (p.C_N - p.C_T * (1 + (1 - p.eps) / p.r_h))
        K[j + 1, j + 1] -= 2 * chi * mu * u**2 * l
    cn = (1 - p.f_n) * chi * mu
    C[:2, :2] += cn * u * np.array([[1, -l1], [-l1, l1**2]])
    K[0, 1] += cn * u**2
    K[1, 1] -= cn * u**2 * l1
    ct = (1 - p.f_t) * chi * mu
    C[2:, 2:] += ct * u * np.array([[1, l2], [l2, l2**2]])
    kt = mu * ((1 - p.f_t) * chi - 2 * p.C_b / pi)
    K[2, 3] += kt * u**2
    K[3, 3] += kt * u**2 * l2
    return M, C, K


def test_two_car_assembly_matches_hand_written() -> None:
    p = TrainParameters(
        half_length=[6.5, 7.5], mass=[12.0, 16.0], inertia=[150.0, 310.0],
        k_f=[1.1, 0.8], k_b=[0.9, 1.3], c_f=[0.02, 0.03], c_b=[0.01, 0.04],
        k_eta=[0.05], k_alpha=[20.0], c_eta=[0.003], c_alpha=[0.5],
        beta=0.7, chi=1.6, mu=0.01, C_N=0.0064, C_T=0.0128, C_b=0.157, drag_damping=0.02,
        f_n=0.6, f_t=0.75, eps=0.4, r_h=1.3,
    )
    for u in (0.0, 3.7, 9.2):
        M, C, K = system_matrices(p, u)
        Mh, Ch, Kh = _hand_two_car(p, u)
        np.testing.assert_allclose(M, Mh, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(C, Ch, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(K, Kh, rtol=1e-13, atol=1e-14)


def test_single_car_assembly_and_closed_form_frequencies() -> None:
    l, m, J, kf, kb = 7.0, 14.0, 240.0, 1.2, 0.7
    batch = _car_batch(1, half_length=[l], mass=[m], inertia=[J], k_f=[kf], k_b=[kb],
                       c_f=[0.05], c_b=[0.02], k_eta=np.zeros(0), k_alpha=np.zeros(0),
                       c_eta=np.zeros(0), c_alpha=np.zeros(0))
    p = batch.base
    u = 2.5
    M, C, K = (x[0] for x in assemble(batch).at(u))
    chi, mu, b = p.chi, p.mu, p.beta
    my = m + 2 * chi * mu * l
    ja = J + 2 / 3 * chi * mu * l**3
    cn, ct = (1 - p.f_n) * chi * mu, (1 - p.f_t) * chi * mu
    kt = mu * ((1 - p.f_t) * chi - 2 * p.C_b / math.pi)
    visc = 2 * mu * l / math.pi * (u * p.C_N + p.drag_damping)
    np.testing.assert_allclose(M, np.diag([my, ja]))
    # the single car is both nose and tail
    C_h = np.array([
        [0.07 + visc + (cn + ct) * u,
         b * l * (0.02 - 0.05) + 2 * chi * mu * u * l + (ct - cn) * u * l],
        [b * l * (0.02 - 0.05) - 2 * chi * mu * u * l + (ct - cn) * u * l,
         b**2 * l**2 * 0.07 + visc * l**2 / 3 + (cn + ct) * u * l**2],
    ])
    np.testing.assert_allclose(C, C_h, rtol=1e-13)
    K_h = np.array([
        [kf + kb, b * l * (kb - kf) + u**2 * (2 * mu * l / math.pi * (
            p.C_N - p.C_T * (1 + (1 - p.eps) / p.r_h)) + cn + kt)],
        [b * l * (kb - kf), b**2 * l**2 * (kf + kb) - 2 * chi * mu * u**2 * l
         + u**2 * l * (kt - cn)],
    ])
    np.testing.assert_allclose(K, K_h, rtol=1e-13)
    # closed form at u = 0: 2x2 symmetric-definite problem
    M0, _, K0 = (x[0] for x in assemble(batch).at(0.0))
    tr = K0[0, 0] / my + K0[1, 1] / ja
    det = (K0[0, 0] * K0[1, 1] - K0[0, 1] ** 2) / (my * ja)
    w2 = np.array([tr / 2 - math.sqrt(tr**2 / 4 - det), tr / 2 + math.sqrt(tr**2 / 4 - det)])
    res = modal_analysis(batch)
    np.testing.assert_allclose(res.omega[0], np.sqrt(w2), rtol=1e-12)


def test_single_symmetric_car_decouples() -> None:
    """k_f = k_b: bounce sqrt(2k/m_y) and yaw sqrt(2k beta^2 l^2 / J_a) (Table 1 car)."""
    p = TrainParameters.paper()
    l = p.half_length[0]
    batch = _car_batch(1, half_length=[l], mass=[2 * l], inertia=[p.inertia[0]], k_f=[1.0],
                       k_b=[1.0], c_f=[0.0], c_b=[0.0], k_eta=np.zeros(0),
                       k_alpha=np.zeros(0), c_eta=np.zeros(0), c_alpha=np.zeros(0))
    chi, mu = batch.base.chi, batch.base.mu
    wy = math.sqrt(2 / (2 * l + 2 * chi * mu * l))
    wa = math.sqrt(2 * 0.72**2 * l**2 / (p.inertia[0] + 2 / 3 * chi * mu * l**3))
    np.testing.assert_allclose(modal_analysis(batch).omega[0], sorted([wy, wa]), rtol=1e-12)
    assert wy == pytest.approx(0.3740, abs=1e-3)  # the ordered train's lowest cluster


def test_batched_assembly_equals_members() -> None:
    rng = np.random.default_rng(3)
    base = TrainParameters.paper(n_cars=5)
    members = [base.replace(k_f=base.k_f * (1 + rng.uniform(0, 0.1, 5)),
                            mass=base.mass * (1 + rng.uniform(0, 0.1, 5))) for _ in range(4)]
    parts = assemble(TrainBatch.stack(members))
    for i, q in enumerate(members):
        for X, Y in zip(parts.at(4.0), system_matrices(q, 4.0), strict=True):
            np.testing.assert_allclose(X[i], Y, rtol=1e-14)


def test_rigid_joint_basis_satisfies_constraint() -> None:
    l = np.array([6.0, 7.0, 8.0, 5.5])
    T = rigid_joint_basis(l)
    q = T @ np.random.default_rng(0).normal(size=5)
    y, a = q[0::2], q[1::2]
    np.testing.assert_allclose(y[1:] - l[1:] * a[1:], y[:-1] + l[:-1] * a[:-1], atol=1e-14)
    assert np.linalg.matrix_rank(T) == 5


def test_paper_lowest_frequency() -> None:
    res = modal_analysis(TrainParameters.paper(), n_modes=3)
    assert res.omega[0] == pytest.approx(0.374, abs=1e-3)
    M, _, _ = system_matrices(TrainParameters.paper(), 0.0)
    np.testing.assert_allclose(res.shapes.T @ M @ res.shapes, np.eye(3), atol=1e-12)
    # mode 1 has no node, mode 2 one, mode 3 two (sign changes of the lateral displacement)
    y = res.shapes[0::2]
    nodes = [int(np.sum(np.diff(np.sign(y[:, k])) != 0)) for k in range(3)]
    assert nodes == [0, 1, 2]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"k_f": np.ones(15)}, "k_f"),
        ({"k_eta": np.ones(16)}, "k_eta"),
        ({"k_b": -np.ones(16)}, "k_b"),
        ({"mass": np.r_[np.ones(15), -1.0]}, "mass"),
        ({"mass": np.r_[np.ones(15), 0.0]}, "mass"),
        ({"k_alpha": np.r_[np.ones(14), np.nan]}, "k_alpha"),
        ({"mu": float("nan")}, "mu"),
        ({"beta": 1.5}, "beta"),
        ({"f_t": -0.1}, "f_t"),
        ({"chi": 0.5}, "chi"),
        ({"half_length": [7.0]}, "half_length"),
    ],
)
def test_invalid_parameters_name_field_and_range(change: dict, field: str) -> None:
    p = TrainParameters.paper()
    with pytest.raises(ParameterError, match=field) as err:
        dataclasses.replace(p, **change)
    assert isinstance(err.value, ValueError)
    msg = str(err.value)
    assert ("range" in msg) or ("expected length" in msg) or (">= 2" in msg)


def test_n_cars_below_two_rejected() -> None:
    with pytest.raises(ParameterError, match="n_cars"):
        TrainParameters.paper(n_cars=1)
    with pytest.raises(ParameterError, match=r"n_cars >= 2"):
        TrainParameters.paper().replace(
            half_length=[7.0], mass=[14.0], inertia=[1.0], k_f=[1.0], k_b=[1.0], c_f=[0.0],
            c_b=[0.0], k_eta=[], k_alpha=[], c_eta=[], c_alpha=[])


def test_replace_revalidates_and_freezes() -> None:
    p = TrainParameters.paper()
    q = dataclasses.replace(p, k_f=np.full(16, 2.0))
    assert q.k_f[0] == 2.0 and p.k_f[0] == 1.0
    with pytest.raises(ValueError):
        q.k_f[0] = 3.0  # arrays are read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        q.beta = 0.5  # type: ignore[misc]
    assert TrainParameters.from_dict(q.as_dict()) == q


def test_si_keys_are_declared_as_from_si_takes_them() -> None:
    """The study's [model.si] keys are declared (no signature probe); they must stay from_si's."""
    taken = [n for n in inspect.signature(TrainParameters.from_si).parameters
             if n not in ("n_cars", "model", "rigid_joints")]
    assert list(TrainParameters.SI_FIELDS) == taken
    assert MODELS["LTB"].si_keys == MODELS["LEB"].si_keys == TrainParameters.SI_FIELDS


@pytest.mark.parametrize("name", ["LTB", "LEB"])
def test_the_trains_are_registered_models(name: str) -> None:
    p = TrainParameters.paper(name)
    model = model_of(p)
    assert model is MODELS[name] and model.name == name and model.has_flow
    parts, T = solver_parts(p)
    assert parts.n == model.n_dof(p) == (p.n_cars + 1 if p.rigid_joints else 2 * p.n_cars)
    assert (T is not None) == p.rigid_joints
    assert set(model.unused_fields(p)) == ({"k_eta", "c_eta"} if p.rigid_joints else set())
    assert model.fields == (TrainParameters.CAR_FIELDS + TrainParameters.COUPLER_FIELDS
                            + TrainParameters.SCALAR_FIELDS)
    batch = TrainBatch.stack([p, p.replace(k_f=p.k_f * 1.1)])
    assert batch.size == 2 and batch.member(1).k_f[0] == pytest.approx(1.1)
