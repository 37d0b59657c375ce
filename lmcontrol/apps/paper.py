"""``lmcontrol paper``: the paper's section 5 (inverted pendulum on a cart), end to end.

For each case the model is built at the paper's settings (70 x 70 boxes, 10 sample points per
box, 17 controls), the LP is solved (by default with certified policy iteration, whose answer
the certificate proves optimal for the paper's primal and dual LPs), and the closed loop is
simulated from 8 initial conditions per box over 100 steps with the true noise. Every figure of
the section is written (PNG, PDF or SVG; titles name the case and gamma, every axis and colour
bar has its unit, time is in seconds), with ``report.md`` and ``report.json``.

The figures we report are measured, never tuned: where they differ from the paper's, the report
says so and gives what we measured.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..io.container import atomic_open, atomic_write_text, to_jsonable
from ..solvers import DEFAULT_GAMMA, DEFAULT_SOLVER
from ..validation import check_choice, check_int

__all__ = ["run_paper", "PAPER_CASES", "DEFAULT_GAMMA", "PaperCase", "FIGURE_FORMATS",
           "DEFAULT_DPI"]

#: Figure formats of ``lmcontrol paper --format``.
FIGURE_FORMATS = ("png", "pdf", "svg")
#: Resolution of raster figures (``--dpi``); vector formats ignore it except for images.
DEFAULT_DPI = 150


@dataclass(frozen=True)
class PaperCase:
    """One experiment of the paper's section 5."""

    case: str
    noise: str
    title: str = ""
    sigma: float = 0.1
    p: float = 0.85
    paper_attracted_fraction: float = 1.0
    paper_statement: str = ""
    all_figures: bool = False


PAPER_CASES = (
    PaperCase("case1_damping_sigma0.1", "damping", "Case 1: random damping, σ = 0.1",
              sigma=0.1, paper_attracted_fraction=1.0,
              paper_statement="close to 100% of initial conditions attracted", all_figures=True),
    PaperCase("case2_erasure0.15", "erasure", "Case 2: input erasure 0.15", p=0.85,
              paper_attracted_fraction=0.97,
              paper_statement="more than 97% attracted for erasure probability 0.15"),
    PaperCase("case2_erasure0.5", "erasure", "Case 2: input erasure 0.5", p=0.5,
              paper_attracted_fraction=0.66,
              paper_statement="only 66% attracted for erasure probability 0.5"),
)

#: Initial state of the open- versus closed-loop sample trajectories.
SAMPLE_X0 = (2.0, 0.0)


def run_paper(
    out: str | Path = "lmcontrol-paper",
    quick: bool = False,
    solver: str = DEFAULT_SOLVER,
    gamma: float | None = None,
    boxes: int | None = None,
    quiet: bool = False,
    figures: bool = True,
    *,
    fmt: str = "png",
    dpi: int = DEFAULT_DPI,
) -> dict[str, Any]:
    """Run the paper's section 5 and write figures, ``report.md`` and ``report.json``.

    Parameters
    ----------
    out
        Output folder (created).
    quick
        A coarse grid (24 x 24 boxes, 5 samples per box, 4 initial states per box) that runs in
        well under a minute; the full run uses the paper's settings.
    solver
        Backend of :func:`lmcontrol.solve`.
    gamma
        The paper's gamma; default :data:`DEFAULT_GAMMA`. Where it is not stabilizable for a
        case (beyond ``gamma_max``), the report says so and the case is solved at
        ``1 + (gamma_max - 1) / 2`` instead.
    boxes
        Override the boxes per dimension.
    quiet
        Print nothing (no progress bars either).
    figures
        Write the figures.
    fmt
        Figure format, one of :data:`FIGURE_FORMATS`.
    dpi
        Resolution of raster output (PNG, and images inside PDF/SVG).

    Returns
    -------
    dict
        The content of ``report.json``: ``{"settings": ..., "cases": [...], "figures": ...}``.
    """
    fmt = check_choice("fmt", fmt, FIGURE_FORMATS)
    dpi = check_int("dpi", dpi, minimum=10, maximum=2400)
    if boxes is not None:
        boxes = check_int("boxes", boxes, minimum=2)
    if figures:  # before anything is written: a missing matplotlib leaves no empty folder
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot  # noqa: F401
    run = _PaperRun(Path(out), quick, solver, DEFAULT_GAMMA if gamma is None else float(gamma),
                    boxes or (24 if quick else 70), 5 if quick else 10, 4 if quick else 8,
                    quiet, figures, fmt, dpi)
    run.out.mkdir(parents=True, exist_ok=True)
    cases, figs = _run_cases(run)
    report = {"settings": run.settings(), "cases": cases, "figures": figs}
    _write_report(run, report)
    return report


@dataclass(frozen=True)
class _PaperRun:
    """The settings of one ``lmcontrol paper`` run, checked."""

    out: Path
    quick: bool
    solver: str
    gamma: float  # the default gamma of every case
    boxes: int  # per dimension
    samples: int  # sample points per box of the build
    sim_samples: int  # initial states per box of the simulation
    quiet: bool
    figures: bool
    fmt: str
    dpi: int
    steps: int = 100

    def settings(self) -> dict[str, Any]:
        """``report.json``'s settings (the controls read off the cases' systems)."""
        import lmcontrol as lmc

        controls = {_system(case).n_controls for case in PAPER_CASES}
        return {"boxes": [self.boxes, self.boxes], "samples_per_box": self.samples,
                "controls": controls.pop() if len(controls) == 1 else sorted(controls),
                "simulation_samples_per_box": self.sim_samples, "steps": self.steps,
                "solver": self.solver, "gamma": self.gamma, "quick": self.quick, "seed": 0,
                "simulation_seed": 1, "figure_format": self.fmt, "dpi": self.dpi,
                "lmcontrol": lmc.__version__}


def _system(case: PaperCase) -> Any:
    """The true system of a case: the paper's cart pendulum with the case's noise."""
    import lmcontrol as lmc

    return lmc.systems.cart_pendulum(noise=case.noise, sigma=case.sigma, p=case.p)


def _run_cases(run: _PaperRun) -> tuple[list[dict[str, Any]], dict[str, list[str]]]:
    """The uncontrolled phase portrait, then every case of :data:`PAPER_CASES` in order,
    behind one progress bar: the report's rows and the figures written."""
    from ..progress import progress

    bar = progress(total=len(PAPER_CASES) * len(_PHASES) + bool(run.figures),
                   desc="lmcontrol paper", unit="phase", disable=run.quiet, leave=False)
    say = (lambda *a: None) if run.quiet else bar.write
    say(f"lmcontrol paper: {run.boxes} x {run.boxes} boxes, {run.samples} samples per box, "
        f"solver {run.solver}, gamma {run.gamma:g}{' (quick)' if run.quick else ''}")
    cases: list[dict[str, Any]] = []
    figs: dict[str, list[str]] = {}
    fig = _Figures(run.out, run.fmt, run.dpi)
    try:
        if run.figures:
            bar.set_postfix_str("phase portrait")
            figs["uncontrolled"] = _phase_portrait(fig)
            bar.update(1)
        for case in PAPER_CASES:
            row, names = _run_case(run, case, fig, bar)
            if names is not None:
                figs[case.case] = names
            cases.append(row)
            say(f"  {case.case}: gamma {row['gamma']:.4g}, {row['status']}, objective "
                f"{row['objective']:.6g}, attracted {_pct(row['attracted_fraction'])} "
                f"(paper {_pct(case.paper_attracted_fraction)})")
    finally:
        bar.close()
    return cases, figs


def _phase_portrait(fig: _Figures) -> list[str]:
    import lmcontrol as lmc

    nominal = lmc.systems.cart_pendulum(noise="none")
    return fig.save("phase_portrait", lmc.plotting.plot_phase_portrait, nominal,
                    title="Phase portrait of the uncontrolled pendulum (u = 0)")


def _run_case(run: _PaperRun, case: PaperCase, fig: _Figures, bar: Any
              ) -> tuple[dict[str, Any], list[str] | None]:
    """One case: build, gamma_max, solve, simulate (where a policy is certified), figures.
    Returns its report row and the names of its figures (None where none were drawn)."""
    import lmcontrol as lmc

    from ..mdp.gamma import gamma_max as compute_gamma_max

    def phase(name: str) -> None:
        bar.set_postfix_str(f"{case.case}: {name}")

    phase("build")
    t0 = time.perf_counter()
    system = _system(case)
    model = lmc.discretize(system, boxes=(run.boxes, run.boxes), samples_per_box=run.samples,
                           seed=0, quiet=run.quiet)
    t_build = time.perf_counter() - t0
    bar.update(1)
    phase("gamma_max")
    gm = compute_gamma_max(model)
    bar.update(1)
    g, note = _case_gamma(run.gamma, gm)
    phase("solve")
    sol = lmc.solve(model, gamma=g, solver=run.solver, form="primal")
    bar.update(1)
    row = _row(case, system, sol, g, gm, note, t_build)
    names = None
    if sol.status.has_solution and sol.policy is not None:
        phase("simulate")
        sim = _simulate(run, case, system, model, sol, row)
        bar.update(1)
        if run.figures:
            phase("figures")
            names = _case_figures(fig, case, system, model, sol, sim, g)
    else:
        bar.update(1)
        row["comparison"] = ("no certified policy, so no simulation: " + sol.message)
    bar.update(1)
    return row, names


def _case_gamma(gamma: float, gm: Any) -> tuple[float, str]:
    """The gamma a case is solved at, and a note where it is not ``gamma``: beyond
    ``gamma_max`` the case is solved halfway between 1 and ``gamma_max``'s lower bound."""
    if gamma < gm.lower:
        return gamma, ""
    g = 1.0 + (gm.lower - 1.0) / 2 if gm.lower > 1 else 0.5 * gm.lower
    return g, (f"gamma {gamma:g} is not stabilizable on this partition (gamma_max "
               f"= {gm.value:.6g}); solved at gamma = {g:.6g} instead")


def _row(case: PaperCase, system: Any, sol: Any, g: float, gm: Any, note: str,
         t_build: float) -> dict[str, Any]:
    """A case's report row before its simulation."""
    return {
        "case": case.case, "noise": system.noise.name, "gamma": g,
        "gamma_max": gm.value, "solver": sol.solver, "status": str(sol.status),
        "objective": sol.objective,
        "certificate_ok": bool(sol.certificate is not None and sol.certificate.ok),
        "attracted_fraction": None, "attracted_fraction_exit_rule": None,
        "paper_attracted_fraction": case.paper_attracted_fraction,
        "paper_statement": case.paper_statement, "note": note, "message": sol.message,
        "seconds": {"build": t_build, "solve": sol.times.get("total", float("nan"))},
    }


def _simulate(run: _PaperRun, case: PaperCase, system: Any, model: Any, sol: Any,
              row: dict[str, Any]) -> Any:
    """The closed loop of a case, one rollout read under both exit rules (the noise is the
    same for both); its fractions and the comparison with the paper go into ``row``."""
    import lmcontrol as lmc

    t1 = time.perf_counter()
    sim = lmc.simulate(system, model, sol.policy, samples_per_box=run.sim_samples,
                       steps=run.steps, seed=1, exit="both", quiet=run.quiet)
    sim_exit = sim.exit_rule
    if sim_exit is None:  # simulate(exit="both") promises the exit-rule reading
        from ..errors import LmcontrolError

        raise LmcontrolError("internal error: simulate(exit='both') returned no "
                             "exit-rule reading (this is a bug in lmcontrol; "
                             "please report it)")
    row["seconds"]["simulate"] = time.perf_counter() - t1
    row["attracted_fraction"] = float(sim.attracted_fraction)
    row["attracted_fraction_exit_rule"] = float(sim_exit.attracted_fraction)
    row["comparison"] = _compare_with_paper(row["attracted_fraction"], case)
    return sim


def _write_report(run: _PaperRun, report: dict[str, Any]) -> None:
    """``report.json`` and ``report.md``, and the table on the terminal."""
    atomic_write_text(run.out / "report.json", json.dumps(to_jsonable(report), indent=1))
    atomic_write_text(run.out / "report.md", _markdown(report))
    if run.quiet:
        return
    figs = report["figures"]
    print("")
    print(_table(report["cases"]))
    print(f"\nwrote {run.out / 'report.md'}, {run.out / 'report.json'} and "
          f"{sum(len(v) for v in figs.values())} figures ({run.fmt})")


#: The phases of one case (the progress bar counts them).
_PHASES = ("build", "gamma_max", "solve", "simulate", "figures")


def _compare_with_paper(ours: float, case: PaperCase) -> str:
    diff = ours - case.paper_attracted_fraction
    if case.case.startswith("case1"):
        agrees = ours >= 0.97
    elif case.paper_attracted_fraction >= 0.97:
        agrees = ours >= 0.97
    else:
        agrees = abs(diff) <= 0.05
    verdict = "agrees with" if agrees else "differs from"
    return (f"measured {_pct(ours)} attracted; this {verdict} the paper's statement "
            f"({case.paper_statement}); difference {100 * diff:+.1f} points")


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.2f}%"


class _Figures:
    """Saves figures into ``out`` in one format, atomically and with reproducible bytes."""

    def __init__(self, out: Path, fmt: str, dpi: int):
        self.out, self.fmt, self.dpi = out, fmt, dpi

    def save(self, stem: str, fn: Any, *args: Any, **kwargs: Any) -> list[str]:
        """Draw ``fn(*args, **kwargs)`` (a plotting function returning its Axes) and write it
        as ``stem.<format>``."""
        return self.write(stem, fn(*args, **kwargs).figure)

    def write(self, stem: str, figure: Any) -> list[str]:
        """Write ``figure`` as ``stem.<format>`` and close it."""
        import matplotlib.pyplot as plt

        name = f"{stem}.{self.fmt}"
        # no creation dates in PDF/SVG, fixed SVG ids: the same run writes the same bytes
        metadata = {"png": {}, "pdf": {"CreationDate": None}, "svg": {"Date": None}}[self.fmt]
        try:
            with plt.rc_context({"svg.hashsalt": "lmcontrol"}), \
                    atomic_open(self.out / name, "wb") as fh:
                figure.savefig(fh, format=self.fmt, dpi=self.dpi, bbox_inches="tight",
                               metadata=metadata)
        finally:
            plt.close(figure)
        return [name]


def _case_figures(fig: _Figures, case: PaperCase, system: Any, model: Any, sol: Any,
                  sim: Any, gamma: float) -> list[str]:
    import lmcontrol as lmc

    pl = lmc.plotting
    c = case.case
    head = f"{case.title or c}, γ = {gamma:.4g}"
    dt = float(system.dt) if system.dt is not None else None
    names = []
    names += fig.save(f"{c}_attraction_curve", pl.plot_attraction_curve, sim,
                      reference=case.paper_attracted_fraction, dt=dt,
                      label=f"simulation ({100 * sim.attracted_fraction:.1f} % at the end)",
                      title=f"{head}\ninitial states attracted over time")
    # one colour scale for every case (0-100 % not attracted): colours compare across cases
    names += fig.save(f"{c}_attraction_map", pl.plot_attraction_map, sim, model,
                      title=f"{head}\nwhere initial states are not attracted after "
                            f"{sim.steps} steps")
    names += fig.save(f"{c}_control_map", pl.plot_control_map, model, sol.policy,
                      title=f"{head}\noptimal control per box")
    if case.all_figures:
        names += fig.save(f"{c}_lyapunov_measure", pl.plot_lyapunov_measure, model, sol.mu,
                          density=True,
                          title=f"{head}\nLyapunov measure density of the closed loop")
        names += fig.save(f"{c}_value_function", pl.plot_value_function, model, sol.V,
                          title=f"{head}\noptimal cost")
        x0 = np.asarray(SAMPLE_X0)
        steps = 100
        open_loop = lmc.trajectory(system, x0, steps=steps, seed=1)
        closed = lmc.trajectory(system, x0, steps=steps, policy=sol.policy, model=model, seed=1)
        start = ", ".join(f"{system.domain.names[k]} = {x0[k]:g}" for k in range(x0.size))
        for k, comp in enumerate(system.domain.names):
            names += fig.save(f"{c}_trajectory_{comp}", pl.plot_trajectories, dt, open_loop,
                              closed, component=k, domain=system,
                              title=f"{head}\nsample trajectory from {start}")
        # the controls applied along the closed-loop trajectory: the same feedback law
        u = lmc.controller(model, sol, system=system)(closed[:-1])
        lo, hi = float(model.controls.min()), float(model.controls.max())
        for k in range(u.shape[1]):
            stem = "u" if u.shape[1] == 1 else f"u{k}"
            names += fig.save(f"{c}_trajectory_{stem}", pl.plot_controls, dt, u, component=k,
                              ylabel=system.control_label(k), limits=(lo, hi),
                              title=f"{head}\ncontrol along the closed-loop trajectory")
    return names


def _table(cases: list[dict[str, Any]]) -> str:
    head = (f"{'case':<26}{'gamma':>8}{'solver':>8}{'status':>12}{'cert':>6}"
            f"{'attracted':>11}{'paper':>9}{'exit rule':>11}")
    lines = [head, "-" * len(head)]
    for r in cases:
        lines.append(
            f"{r['case']:<26}{r['gamma']:>8.4g}{r['solver']:>8}{r['status']:>12}"
            f"{'ok' if r['certificate_ok'] else 'FAIL':>6}{_pct(r['attracted_fraction']):>11}"
            f"{_pct(r['paper_attracted_fraction']):>9}{_pct(r['attracted_fraction_exit_rule']):>11}"
        )
    return "\n".join(lines)


def _markdown(report: dict[str, Any]) -> str:
    s = report["settings"]
    lines = [
        "# lmcontrol paper: inverted pendulum on a cart (section 5)",
        "",
        f"Settings: {s['boxes'][0]} x {s['boxes'][1]} boxes, {s['samples_per_box']} sample "
        f"points per box, {s['controls']} controls, solver `{s['solver']}`, default gamma "
        f"{s['gamma']:g}; simulation: {s['simulation_samples_per_box']} initial states per box, "
        f"{s['steps']} steps, true noise, saturated LQR inside the target. "
        f"lmcontrol {s['lmcontrol']}{' (quick run)' if s['quick'] else ''}.",
        "",
        "```",
        _table(report["cases"]),
        "```",
        "",
        "`attracted` keeps states on the domain (|xdot| <= 10 saturates, as in the "
        "discretization); `exit rule` counts a state that leaves the domain as lost.",
        "",
    ]
    for r in report["cases"]:
        lines += [f"## {r['case']}", "",
                  f"- noise: {r['noise']}; gamma {r['gamma']:.6g} (gamma_max of this model "
                  f"{r['gamma_max']:.6g})",
                  f"- {r['solver']}: {r['status']}, objective {r['objective']:.10g}, "
                  f"certificate {'ok' if r['certificate_ok'] else 'FAILED'}",
                  f"- {r['comparison']}"]
        if r["note"]:
            lines.append(f"- note: {r['note']}")
        lines.append("")
        for name in report["figures"].get(r["case"], []):
            lines.append(f"![{name}]({name})")
        lines.append("")
    for name in report["figures"].get("uncontrolled", []):
        lines += ["## Uncontrolled system", "", f"![phase portrait]({name})", ""]
    return "\n".join(lines)
