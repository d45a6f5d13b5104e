"""The disorder distribution family: registry, inverse CDFs, moments, the study's union."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pydantic
import pytest
from numpy.typing import ArrayLike
from scipy import stats

from pipeline.codes import FloatArray
from pipeline.model.distributions import (
    DISTRIBUTIONS,
    Distribution,
    LogNormal,
    Normal,
    TruncatedNormal,
    Uniform,
    parse_distribution,
)
from pipeline.study import StudyError, resolve_study

MEMBERS: list[tuple[Distribution, object]] = [
    (Uniform(low=-0.3, high=0.7), stats.uniform(-0.3, 1.0)),
    (Normal(sigma=0.2, mean=0.1), stats.norm(0.1, 0.2)),
    (TruncatedNormal(sigma=0.2, low=-0.9, high=0.5), stats.truncnorm(-4.5, 2.5, 0.0, 0.2)),
    (TruncatedNormal(sigma=0.05, mean=-0.1, low=0.1, high=math.inf),
     stats.truncnorm(4.0, math.inf, -0.1, 0.05)),  # right tail: the mirrored branch
    (LogNormal(sigma=0.4, mu=-0.2), stats.lognorm(0.4, -1.0, math.exp(-0.2))),
]


def test_registry_order_is_the_study_choices() -> None:
    assert list(DISTRIBUTIONS) == ["uniform", "normal", "truncated_normal", "lognormal"]
    for name, cls in DISTRIBUTIONS.items():
        assert cls.model_fields["type"].default == name


@pytest.mark.parametrize(("dist", "ref"), MEMBERS, ids=lambda m: getattr(m, "type", ""))
def test_ppf_moments_and_lowest_against_scipy(dist: Distribution, ref: object) -> None:
    u = np.linspace(1e-6, 1 - 1e-6, 201)
    np.testing.assert_allclose(dist.ppf(u), ref.ppf(u), rtol=1e-9, atol=1e-12)  # type: ignore[attr-defined]
    mean, var = ref.stats(moments="mv")  # type: ignore[attr-defined]
    assert dist.delta_mean == pytest.approx(float(mean), rel=1e-9, abs=1e-12)
    assert dist.delta_std == pytest.approx(math.sqrt(float(var)), rel=1e-9)
    assert dist.lowest_delta() <= float(dist.ppf(np.array([1e-300]))[0])
    x = dist.sample(np.random.default_rng(1), 20_000)
    assert abs(x.mean() - dist.delta_mean) < 5 * dist.delta_std / math.sqrt(x.size)
    assert parse_distribution(dist.model_dump()) == dist
    assert dist.describe() and dist.symbol()


def test_descriptions_for_attrs() -> None:
    assert Uniform(low=0, high=0.1).describe() == "uniform [0, 0.1]"
    assert (TruncatedNormal(sigma=0.1, low=-1, high=math.inf).describe()
            == "normal (mean 0, sigma 0.1) truncated to [-1, inf]")
    assert LogNormal(sigma=0.3).describe() == "lognormal factor exp(0 + 0.3 z)"
    assert Normal(sigma=0.1).lowest_delta() == -math.inf


def test_validation_and_drawability() -> None:
    with pytest.raises(pydantic.ValidationError, match="unknown|Extra inputs"):
        parse_distribution({"type": "uniform", "low": 0, "high": 1, "hihg": 2})
    with pytest.raises(pydantic.ValidationError, match="does not match any of the expected"):
        parse_distribution({"type": "gauss", "sigma": 1})
    with pytest.raises(ValueError, match="high: must be finite"):
        Uniform(low=0, high=math.inf).check_drawable()
    with pytest.raises(ValueError, match="mean and sigma must be finite"):
        TruncatedNormal(sigma=0.1, mean=math.inf, low=0, high=1).check_drawable()


def test_a_member_registers_itself_by_its_type() -> None:
    try:
        class _Triangular(Distribution):
            """A member declared outside the package, as a new file would."""

            type: Literal["triangular_test"] = "triangular_test"
            width: float = pydantic.Field(gt=0)

            def ppf(self, u: ArrayLike) -> FloatArray:
                uu = np.asarray(u, dtype=float)
                return np.asarray(self.width * np.where(uu < 0.5, np.sqrt(2 * uu) - 1,
                                                        1 - np.sqrt(2 * (1 - uu))))

            def lowest_delta(self) -> float:
                return -self.width

            @property
            def delta_mean(self) -> float:
                return 0.0

            @property
            def delta_std(self) -> float:
                return self.width / math.sqrt(6.0)

            def describe(self) -> str:
                return f"triangular [-{self.width:g}, {self.width:g}]"

            def symbol(self) -> str:
                return f"T({self.width:g})"

        assert DISTRIBUTIONS["triangular_test"] is _Triangular
        x = _Triangular(width=0.2).sample(np.random.default_rng(0), 50_000)
        assert x.std() == pytest.approx(0.2 / math.sqrt(6.0), rel=0.02)
        with pytest.raises(TypeError, match="already taken"):
            type("Again", (Distribution,), {"__annotations__": {"type": "Literal['uniform']"},
                                            "type": "uniform", "__module__": __name__})
        with pytest.raises(TypeError, match="declare type"):
            type("Untyped", (Distribution,), {"__module__": __name__})
    finally:
        DISTRIBUTIONS.pop("triangular_test", None)


def test_studies_refuse_the_unbounded_member_by_its_type() -> None:
    data = {"name": "t", "realizations": 2, "seed": 1, "model": {"n_cars": 4},
            "analyses": {"modal": {"n_modes": 2}},
            "disorder": [{"kind": "distributed", "properties": ["k_f"],
                          "distribution": {"type": "normal", "sigma": 0.1}}]}
    with pytest.raises(StudyError, match=r"distribution\.type: 'normal' is unbounded"):
        resolve_study(data)
