"""A rare-event store's page content (subset simulation) for the one report builder
(:func:`pipeline.report.build_report`): the estimate with its interval and CoV, and the levels;
its figures are the ``store_kind="rare_event"`` ones of
:data:`~pipeline.report.figures.REPORT_FIGURES` (docs/rare_events.md tells how to read it)."""

from __future__ import annotations

import html

import numpy as np
import pandas as pd
import xarray as xr
from scipy.special import ndtr

from pipeline._version import __version__
from pipeline.report.page import CSS
from pipeline.report.registry import FigureContext, Page, RareCompletion

__all__ = ["rare_page"]


def rare_page(ds: xr.Dataset) -> Page:
    """The content of a rare-event store's page: the estimate, the levels' table and the
    rare-event figures.

    Parameters
    ----------
    ds : xarray.Dataset
        A rare-event store (:func:`pipeline.results.open_store`).

    Returns
    -------
    Page
    """
    if ds.attrs.get("method") == "active_learning":
        return _active_page(ds)
    n = int((ds["level_evaluations"] > 0).sum())
    done = int(ds["model_evaluations"]) > 0
    n_ev = (int(ds["model_evaluations"]) if done
            else int(ds["level_evaluations"].values[:n].sum()))
    comp: RareCompletion = {"complete": done, "levels_done": n,
                            "progress": f"{n} levels, {n_ev} model evaluations, "
                                        f"{'complete' if done else 'incomplete'}"}
    levels = pd.DataFrame({
        "level": np.arange(n), "threshold": ds["level_threshold"].values[:n],
        "conditional_probability": ds["level_probability"].values[:n],
        "cov": ds["level_cov"].values[:n], "gamma": ds["level_gamma"].values[:n],
        "acceptance": ds["level_acceptance"].values[:n],
        "evaluations": ds["level_evaluations"].values[:n]})
    a = ds.attrs
    if done:
        p, (lo, hi) = float(ds.event_probability), ds.event_probability_ci.values
        kind = ("importance stage" if "importance_used" in ds and int(ds.importance_used)
                else "Au-Beck")
        conv = ("" if int(ds.event_converged) else " <b>Not converged</b> (max_levels): "
                f"read the bound {float(ds.event_bound):.3g}.")
        est = (f"<p>P[u_cr &lt; {float(a['threshold']):g}] = <b>{p:.4g}</b> "
               f"[{float(lo):.3g}, {float(hi):.3g}] ({float(a['confidence']):.0%} interval), "
               f"CoV {float(ds.event_cov):.3f} ({kind}), {float(ds.event_cov_interval):.3f} "
               f"(interval), from {int(ds.model_evaluations)} model evaluations; plain Monte "
               f"Carlo would need {float(ds.plain_mc_evaluations):.3g}.{conv}</p>")
        if "importance_used" in ds:
            est += _importance_paragraph(ds)
    else:
        est = f"<p><b>Incomplete</b>: {n} levels done; run the study again to resume.</p>"

    def page_html(blocks: list[str], notes_list: list[str]) -> str:
        notes = "".join(f"<li>{html.escape(x)}</li>" for x in notes_list)
        return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,">
<title>Report: {html.escape(str(a.get("study_name", "")))}</title><style>{CSS}</style></head>
<body><h1>Rare event: {html.escape(str(a.get("study_name", "")))}</h1>
<h2>Estimate</h2>{est}
<h2>Levels</h2>{levels.to_html(index=False, float_format=lambda v: f"{v:.4g}")}
{"<ul class='notes'>" + notes + "</ul>" if notes else ""}
{"".join(blocks)}
<footer>Study {html.escape(str(a.get("study_name", "")))} (hash
{html.escape(str(a.get("study_hash", ""))[:12])}), seed {html.escape(str(a.get("seed", "")))},
p0 = {a.get("p0")}, {a.get("samples_per_level")} samples per level, proposal
{html.escape(str(a.get("proposal", "")))}; pipeline {__version__}. How to read it:
docs/rare_events.md.</footer></body></html>
"""

    return Page("rare_event", comp, {"levels": levels}, FigureContext(ds, xr.Dataset()),
                page_html)


def _importance_paragraph(ds: xr.Dataset) -> str:
    """What the importance stage did, and the subset estimate it replaced (or not)."""
    n, hits = int(ds.sizes["importance_sample"]), int(ds.importance_hits)
    lo, hi = (float(x) for x in ds.subset_probability_ci.values)
    sub = (f"subset simulation alone: {float(ds.subset_probability):.4g} [{lo:.3g}, {hi:.3g}]"
           f" (interval CoV {float(ds.subset_cov_interval):.3f})")
    if int(ds.importance_used):
        return (f"<p>The estimate is the importance stage's: {n} samples after the levels, "
                f"90 % of them drawn where a quadratic surrogate of u_cr (fitted to every "
                f"level's samples) is below the threshold, {hits} in the event, "
                f"{int(ds.importance_outside)} of them outside the surrogate's event; "
                f"{sub}.</p>")
    return (f"<p>The importance stage ({n} samples) found only {hits} samples in the event and "
            f"is not used: the estimate is the {sub}.</p>")


def _corrected(ds: xr.Dataset, p: float, lo: float, hi: float, learned: float, n: int,
               conv: str) -> str:
    """The estimate paragraph of a store with a correction stage."""
    a = ds.attrs
    mp, mm = (float(x) for x in ds.event_misclassified.values)
    alpha = float(ds.event_correction_factor)
    dis = int(ds.event_surrogate_disagrees)
    if int(ds.event_correction_failing) == 0:
        return (f"<p><b>No estimate</b>: none of the {n} correction searches, drawn from the "
                f"surrogate's failure density (P_eps = "
                f"{float(ds.event_augmented_probability):.4g}), is in the event u_cr &lt; "
                f"{float(a['threshold']):g}. The surrogate's failure region misses the event "
                f"(its own estimate was {learned:.4g}); the only statement is the bound "
                f"P &lt; {hi:.3g}, a rule of three on those searches. Rerun with more "
                f"max_evaluations, another seed, or subset simulation.{conv}</p>")
    return (f"<p>P[u_cr &lt; {float(a['threshold']):g}] = <b>{p:.4g}</b> "
            f"[{lo:.3g}, {hi:.3g}] ({float(a['confidence']):.0%} interval) by active "
            f"learning with a correction stage: the surrogate's failure probability "
            f"P_eps = {float(ds.event_augmented_probability):.4g} times alpha = {alpha:.3f}, "
            f"measured by {n} critical-speed searches on samples of the surrogate's failure "
            f"density ({int(ds.event_correction_failing)} of them in the event). CoV "
            f"{float(ds.event_cov):.3f} = P_eps {float(ds.event_cov_sampling):.3f} (+) alpha "
            f"{float(ds.event_cov_classification):.3f}; the interval comes from true searches "
            f"alone, but its CoV leaves out failing trains that the surrogate calls safe with "
            f"confidence, which its density seldom draws (on the 16-car train the real CoV "
            f"was about three times the reported one: docs/rare_events.md, 'What δ_α does "
            f"not see'). Misclassified probability, measured: "
            f"{mp:.3g} called safe that fails, {mm:.3g} called failing that is safe. "
            f"{int(ds.model_evaluations)} searches in all; plain Monte Carlo would need "
            f"{float(ds.plain_mc_evaluations):.3g}.{conv}</p>"
            f"<p>The surrogate alone (the last learning round) said {learned:.4g}: "
            + ("<b>it disagrees</b> with the corrected estimate beyond alpha's interval, "
               "so read the corrected one (the surrogate has not learned the event)."
               if dis else "alpha's interval contains 1: the surrogate agrees.")
            + " To compare with a subset-simulation store of the same question: "
            "<code>pipeline.results.rare_agreement(a, b)</code>.</p>")


def _active_page(ds: xr.Dataset) -> Page:
    """An active-learning store's page: the estimate with its two errors, the rounds' table,
    the pattern given the event and the cars that matter."""
    a = ds.attrs
    done = int(ds["model_evaluations"]) > 0
    n = int(np.count_nonzero(np.isfinite(ds["sample_z"].values[:, 0, 0])))
    batch = int(ds.sizes["sample"])
    comp: RareCompletion = {"complete": done, "levels_done": n,
                            "progress": f"{n} rounds, {n * batch} critical-speed searches, "
                                        f"{'complete' if done else 'incomplete'}"}
    rounds = pd.DataFrame({
        "round": np.arange(n), "P_s": ds["round_probability"].values[:n],
        "delta_s": ds["round_cov_sampling"].values[:n],
        "delta_c": ds["round_cov_classification"].values[:n],
        "M+": ds["round_misclassified_safe"].values[:n],
        "M-": ds["round_misclassified_failing"].values[:n],
        "calibration": ds["round_calibration"].values[:n],
        "stage": pd.Categorical.from_codes(
            np.asarray(ds["round_stage"].values[:n], dtype=int),
            ["learning", "correction", "learning (correction futile)"])
        if "round_stage" in ds else "learning",
        "searches": np.full(n, batch)})
    cars = pd.DataFrame()
    if done:
        p, (lo, hi) = float(ds.event_probability), ds.event_probability_ci.values
        mp, mm = (float(x) for x in ds.event_misclassified.values)
        nc = int(ds.event_correction_samples) if "event_correction_samples" in ds else 0
        conv = ("" if int(ds.event_converged) else " <b>Not converged</b>: max_evaluations "
                "ended the run before " + ("the CoV met target_cov" if nc else
                "the classification error met target_cov / 2") + "; the interval includes "
                "it, read it rather than the estimate.")
        lp = float(ds.event_learning_probability)
        agree = lp > 0 and lo <= lp <= hi
        if nc:
            est = _corrected(ds, p, float(lo), float(hi), lp, nc, conv)
        else:
            est = (f"<p>P[u_cr &lt; {float(a['threshold']):g}] = <b>{p:.4g}</b> "
                   f"[{float(lo):.3g}, {float(hi):.3g}] ({float(a['confidence']):.0%} interval) by "
                   f"active learning: CoV {float(ds.event_cov):.3f} = sampling "
                   f"{float(ds.event_cov_sampling):.3f} (+) classification "
                   f"{float(ds.event_cov_classification):.3f} (misclassified probability: "
                   f"{mp:.3g} called safe, {mm:.3g} called failing; the GP's sigma read "
                   f"x{float(ds.event_sigma_inflation):.2f}), from "
                   f"{int(ds.model_evaluations)} critical-speed searches; plain Monte Carlo "
                   f"would need {float(ds.plain_mc_evaluations):.3g}.{conv}</p>"
                   f"<p>Cross-check: the last round's surrogate on other streams gave "
                   f"{lp:.4g}, {'inside' if agree else '<b>outside</b>'} the interval"
                   f"{'' if agree else ' (the surrogate is not settled: more max_evaluations)'}"
                   f". To compare with a subset-simulation store of the same question: "
                   f"<code>pipeline.results.rare_agreement(a, b)</code>.</p>")
        beta = float(ds.event_design_beta)
        if np.isfinite(beta):
            pf = float(ndtr(-beta))
            est += (f"<p>The most probable failing sample found (the searched sample in the "
                    f"event of smallest |z|) lies at |z| = {beta:.3f}, u_cr = "
                    f"{float(ds.event_design_critical_speed):.4f}; a FORM estimate from it "
                    f"would be Phi(-|z|) = {pf:.3g}"
                    + (f", {pf / p:.3g} times the estimate" if p > 0 else "")
                    + " (FORM assumes a flat limit state through that point).</p>")
        cars = pd.DataFrame({
            "car": ds["variable_element"].values,
            "importance E[z|event]": ds.event_z_mean.values,
            "std z|event": ds.event_z_std.values,
            "delta|event [%]": 100 * (ds.event_disorder_mean.values - 1),
            "std delta|event [%]": 100 * ds.event_disorder_std.values,
            "delta mean [%]": 100 * (ds.disorder_mean.values - 1),
            "most probable failing delta [%]": 100 * (ds.event_design_factor.values - 1)})
    else:
        est = f"<p><b>Incomplete</b>: {n} rounds done; run the study again to resume.</p>"

    def page_html(blocks: list[str], notes_list: list[str]) -> str:
        notes = "".join(f"<li>{html.escape(x)}</li>" for x in notes_list)
        fmt = lambda v: f"{v:.4g}"  # noqa: E731
        table = (f"<h2>The cars that matter</h2>{cars.to_html(index=False, float_format=fmt)}"
                 if not cars.empty else "")
        return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,">
<title>Report: {html.escape(str(a.get("study_name", "")))}</title><style>{CSS}</style></head>
<body><h1>Rare event: {html.escape(str(a.get("study_name", "")))}</h1>
<h2>Estimate</h2>{est}{table}
<h2>Rounds</h2>{rounds.to_html(index=False, float_format=fmt)}
{"<ul class='notes'>" + notes + "</ul>" if notes else ""}
{"".join(blocks)}
<footer>Study {html.escape(str(a.get("study_name", "")))} (hash
{html.escape(str(a.get("study_hash", ""))[:12])}), seed {html.escape(str(a.get("seed", "")))},
active learning: {a.get("learning_batch")} searches per round, at most
{a.get("max_evaluations")}, surrogate inputs {html.escape(str(a.get("surrogate_space")))},
{a.get("samples_per_level")} samples per level on the surrogate; pipeline {__version__}. How
to read it: docs/rare_events.md.</footer></body></html>
"""

    tables = {"rounds": rounds, **({"cars": cars} if not cars.empty else {})}
    return Page("rare_event", comp, tables, FigureContext(ds, xr.Dataset()), page_html)
