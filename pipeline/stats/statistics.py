"""The Monte Carlo statistics of a study, declared once.

Each :class:`Statistic` says what it estimates (a mean, with a Student-t or bootstrap interval,
or a proportion, with a Wilson interval), its units and descriptions, the analysis it needs,
whether it is per mode, the store variables it reads and how its per-realization value is
computed from them. That one function works on numpy arrays (a block of realizations, in the
stopping rule's monitor) and on xarray variables (``convergence`` and ``summarize``), using
only arithmetic, comparisons and ufuncs, which both support elementwise with the same bits.

A critical-speed statistic counts only the realizations with a valid critical speed
(:meth:`Statistic.counted`): a failed search is neither stable nor unstable, in every one of
them alike.

``pipeline.results.summarize`` and ``convergence``, the study's stopping rule (its validation
and its monitor) and the report's convergence panels derive from :data:`STATISTICS`; a new
statistic is one declaration there.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol, TypeAlias, TypeVar, overload

import numpy as np
from numpy.typing import NDArray

from pipeline.codes import BoolArray, FloatArray, LocalizationClass, SolverFlag

if TYPE_CHECKING:
    import xarray as xr


class StatisticError(ValueError):
    """A statistic name is unknown, or the dataset lacks the variables it needs."""


Kind = Literal["mean", "proportion"]
Needs = Literal["modal", "measures", "critical_speed"]


class Variables(Protocol):
    """The store variables a statistic reads, by store name: a mapping of numpy arrays (a block
    of realizations, a grid point's values as floats) or an xarray Dataset. A variable is used
    only through the arithmetic, comparisons and ufuncs that numpy and xarray both support, so
    its own type is left open."""

    def __contains__(self, name: object, /) -> bool: ...

    def __getitem__(self, name: str, /) -> Any: ...


#: the number of cars a value may scale by: one N, each grid point's N (an xarray variable
#: broadcasting against the variables), or None (not known)
Cars: TypeAlias = "int | xr.DataArray | None"
#: (variables by store name, number of cars or None) -> per-realization value (a numpy array
#: or an xarray variable, as the variables are)
ValueFunction = Callable[[Variables, Cars], Any]
#: the complete realizations: a block's boolean numpy array or a store's xarray variable
Done = TypeVar("Done", BoolArray, "xr.DataArray")


@dataclass(frozen=True)
class Statistic:
    """One Monte Carlo statistic.

    ``name``: as in ``convergence(ds, name)``, a study's ``[stopping] statistic`` and
    ``summarize``'s output variable. ``kind``: "mean" (mean over the realizations that have a
    value; NaN = no value) or "proportion" (of completed realizations whose 0/1 value is 1).
    ``units``; ``description``: what is estimated ("mean of gamma"; ``convergence`` says
    "running <description>"); ``label``: a short axis label; ``needs``: the analysis whose
    results it reads (modal | measures | critical_speed); ``per_mode``: one value per mode;
    ``reads``: the store variables ``value`` takes; ``value(variables, n_cars)``: the
    per-realization value (any dims of the variables broadcast). ``summary``: summarize's
    description (of the quantity for a mean, of the probability for a proportion);
    ``ci_note``: appended to summarize's description of a proportion's interval.
    """

    name: str
    kind: Kind
    units: str
    description: str
    label: str
    needs: Needs
    per_mode: bool
    reads: tuple[str, ...]
    value: ValueFunction
    summary: str
    ci_note: str = ""

    def __post_init__(self) -> None:
        if self.kind == "mean" and not self.name.endswith("_mean"):
            raise ValueError(f"{self.name}: a mean statistic is named <quantity>_mean")

    @property
    def quantity(self) -> str:
        """summarize's name of the quantity: ``<quantity>_mean`` / ``_std`` / ... for a mean,
        the statistic's own name for a proportion."""
        return self.name[: -len("_mean")] if self.kind == "mean" else self.name

    @property
    def interval(self) -> str:
        """The interval's name: 'Wilson' for proportions, 'Student t' for means."""
        return "Wilson" if self.kind == "proportion" else "Student t"

    def counted(self, variables: Variables, done: Done) -> Done:
        """The realizations of ``done`` this statistic counts: for a critical-speed statistic,
        those with a valid critical speed (:func:`speed_valid`), so that a failed search is
        never counted as stable; ``done`` itself for the others.

        Parameters
        ----------
        variables : mapping
            The store's variables (numpy arrays or xarray variables; a Dataset will do).
        done : numpy.ndarray or xarray.DataArray
            Boolean, per realization: complete.

        Returns
        -------
        numpy.ndarray or xarray.DataArray
            Boolean, ``done`` and valid for this statistic.
        """
        return speed_valid(variables, done) if self.needs == "critical_speed" else done

    @overload
    def compute(self, variables: xr.Dataset, n_cars: Cars = None) -> xr.DataArray: ...

    @overload
    def compute(self, variables: Mapping[str, NDArray[np.generic] | float], n_cars: Cars = None
                ) -> FloatArray: ...

    def compute(self, variables: Variables, n_cars: Cars = None) -> FloatArray | xr.DataArray:
        """The per-realization value from ``variables`` (numpy arrays or xarray variables).

        Parameters
        ----------
        variables : mapping
            At least :attr:`reads`, by store name (a Dataset will do).
        n_cars : int, xarray.DataArray or None
            The number of cars (for values that scale by it; an array broadcasting against
            the variables for a store of trains of different length).

        Returns
        -------
        numpy.ndarray or xarray.DataArray
            Floats, the broadcast shape of the variables read; NaN: no value (means) or,
            for proportions, 0 or 1.

        Raises
        ------
        StatisticError
            When a variable it reads is missing.
        """
        missing = [v for v in self.reads if v not in variables]
        if missing:
            raise StatisticError(f"{self.name}: needs {', '.join(missing)}, which the data "
                                 "does not have")
        return self.value(variables, n_cars).astype(float)


def speed_valid(variables: Variables, done: Done) -> Done:
    """``done`` less the realizations without a valid critical speed: solver_flag bit
    STABILITY_INVALID (2: the search failed or the guards rejected its result; stored as
    instability_kind 3 = failed, and as 0 by stores written before that code).

    Parameters
    ----------
    variables : mapping
        With ``solver_flag`` (without it every realization of ``done`` is valid).
    done : numpy.ndarray or xarray.DataArray
        Boolean, per realization.

    Returns
    -------
    numpy.ndarray or xarray.DataArray
        Boolean, the valid realizations of ``done``.
    """
    if "solver_flag" not in variables:
        return done
    return done & ((variables["solver_flag"].astype(int) & int(SolverFlag.STABILITY_INVALID))
                   == 0)


def _read(name: str) -> ValueFunction:
    return lambda v, n: v[name]


def _gamma_n(v: Variables, n_cars: Cars) -> Any:
    if n_cars is None:
        raise StatisticError("gamma_n_mean: needs the number of cars")
    return v["localization_factor"] * n_cars


def _strong(v: Variables, n_cars: Cars) -> Any:
    return v["localization_class"] == LocalizationClass.STRONG


def _unstable(v: Variables, n_cars: Cars) -> Any:
    return ~np.isnan(v["critical_speed"])


def _below_ordered(v: Variables, n_cars: Cars) -> Any:
    u, u_ordered = v["critical_speed"], v["ordered_critical_speed"]
    # an ordered train stable up to u_max (NaN) counts as u_cr = +inf: ~(u >= NaN) is True
    return ~np.isnan(u) & ~(u >= u_ordered)


def _registry(*statistics: Statistic) -> dict[str, Statistic]:
    return {s.name: s for s in statistics}


#: The statistics, declared once: name -> :class:`Statistic` (summarize's order).
STATISTICS: dict[str, Statistic] = _registry(
    Statistic("localization_factor_mean", "mean", "1/car", "mean of gamma", "mean γ (per car)",
              "measures", True, ("localization_factor",), _read("localization_factor"),
              "localization factor gamma (envelope decay rate per car)"),
    Statistic("gamma_n_mean", "mean", "1", "mean of gamma N", "mean γN", "measures", True,
              ("localization_factor",), _gamma_n,
              "gamma N (decay of the envelope over the whole train)"),
    Statistic("participation_ratio_mean", "mean", "1", "mean of PR", "mean PR", "measures", True,
              ("participation_ratio",), _read("participation_ratio"),
              "participation ratio PR (1/N: one car, ~2/3: extended)"),
    Statistic("mac_ordered_mean", "mean", "1", "mean of the MAC", "mean MAC", "measures", True,
              ("mac_ordered",), _read("mac_ordered"),
              "MAC against the ordered mode of the same rank"),
    Statistic("frequency_mean", "mean", "1", "mean of omega", "mean ω", "modal", True,
              ("frequency",), _read("frequency"),
              "dimensionless circular frequency omega at u = 0"),
    Statistic("strong_probability", "proportion", "1", "probability of strong localization",
              "P(strong)", "measures", True, ("localization_class",), _strong,
              "probability of strong localization (localization_class = 2)",
              ci_note=" of the strong-localization probability"),
    Statistic("critical_speed_mean", "mean", "1", "mean of u_cr over unstable realizations",
              "mean u_cr (unstable ones)", "critical_speed", False, ("critical_speed",),
              _read("critical_speed"),
              "critical flow speed u_cr (dimensionless) over realizations unstable below u_max"),
    Statistic("unstable_probability", "proportion", "1",
              "probability of instability below u_max", "P(unstable below u_max)",
              "critical_speed", False, ("critical_speed",), _unstable,
              "probability of instability below u_max"),
    Statistic("below_ordered_probability", "proportion", "1",
              "probability that u_cr < the ordered u_cr", "P(u_cr < ordered u_cr)",
              "critical_speed", False, ("critical_speed", "ordered_critical_speed"),
              _below_ordered, "probability that u_cr is below the ordered train's critical speed"),
)

#: name -> (units, description) of the running estimate (a view of :data:`STATISTICS`).
CONVERGENCE_STATISTICS: dict[str, tuple[str, str]] = {
    s.name: (s.units, f"running {s.description}") for s in STATISTICS.values()}


def statistic(name: str) -> Statistic:
    """The declaration of ``name``.

    Parameters
    ----------
    name : str
        A key of :data:`STATISTICS`.

    Returns
    -------
    Statistic
        Its declaration.

    Raises
    ------
    StatisticError
        For an unknown name (the message lists the choices).
    """
    if name not in STATISTICS:
        raise StatisticError(f"statistic: unknown {name!r}; choose one of "
                             f"{sorted(STATISTICS)}")
    return STATISTICS[name]


def statistic_kind(name: str) -> Kind:
    """'proportion' (Wilson interval) or 'mean' (Student t) for a statistic.

    Parameters
    ----------
    name : str
        A key of :data:`STATISTICS`.

    Returns
    -------
    Kind
        ``"proportion"`` or ``"mean"``.

    Raises
    ------
    StatisticError
        For an unknown name.
    """
    return statistic(name).kind


__all__ = ["CONVERGENCE_STATISTICS", "STATISTICS", "Cars", "Kind", "Needs", "Statistic",
           "StatisticError", "ValueFunction", "Variables", "speed_valid", "statistic",
           "statistic_kind"]
