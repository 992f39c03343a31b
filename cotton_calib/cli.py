"""Click layer: each command parses options, makes one library call and writes its file. Nothing else.

Any ``CottonCalibError`` is printed as one line (``error: …``) with a non-zero exit code, no traceback; so
is any other file-system error (``OSError``), naming its file. Outputs are checked before the work that makes
them (``files.check_output_file`` / ``check_output_dir``), and a command that fails takes back the files it
wrote (``files.removed_on_error``) — except the simulation commands, whose finished runs are kept for resume
(they take back only the empty folders they made).
"""

from __future__ import annotations

import functools
import sys
from contextlib import nullcontext
from pathlib import Path

import click

from . import __version__
from .errors import CottonCalibError


def friendly(fn):
    """Turn library errors into one-line messages and exit codes."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except CottonCalibError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(exc.exit_code)
        except OSError as exc:  # a file-system problem no check foresaw: still one line naming the file
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"error: {where}{exc.strerror or exc}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted: completed runs are kept; re-run the same command to resume", err=True)
            sys.exit(130)

    return wrapper


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="cotton-calib")
def main():
    """Calibrate DEM contact parameters of chopped cotton stems against angle-of-repose tests (LIGGGHTS).

    A CASE is a case folder, its case.toml, or a case the package ships, by its name in cases/ (cases/quick,
    cases/tiny, cases/liang2022), found from any folder."""


def where_options(fn):
    """--workers, --executor, --scheduler: where simulations run (run, calibrate, diagnose, synth)."""
    for opt in reversed([
        click.option("--workers", type=click.IntRange(1, 4096), default=None, help="parallel runs (default: CPU cores)"),
        click.option("--executor", "executor_kind", type=click.Choice(["local", "dask"]), default="local",
                     show_default=True),
        click.option("--scheduler", default=None,
                     help="Dask scheduler address (tcp://host:8786; implies --executor dask); none = LocalCluster"),
    ]):
        fn = opt(fn)
    return fn


def open_executor(kind: str, workers, scheduler):
    """The executor the --workers/--executor/--scheduler options ask for. ``--scheduler`` implies
    ``--executor dask``; with ``--executor local`` given explicitly it is refused (it would be ignored)."""
    from click.core import ParameterSource

    from .errors import InputError
    from .sim.executors import make_executor

    if scheduler and kind == "local":
        source = click.get_current_context().get_parameter_source("executor_kind")
        if source not in (None, ParameterSource.DEFAULT):
            raise InputError(f"--scheduler {scheduler} with --executor local; allowed: --executor dask "
                             f"(or no --executor: --scheduler implies dask), or no --scheduler")
        kind = "dask"
    return make_executor(kind, workers, scheduler)


def executor_options(fn):
    """:func:`where_options` and --force: where and whether simulations run (run, calibrate)."""
    return where_options(click.option("--force", is_flag=True,
                                      help="re-run simulations that already have valid results")(fn))


def case_option(**kw):
    return click.option("--case", "case_path", type=click.Path(path_type=Path), required=True,
                        help="case folder, case.toml or bundled case (cases/quick)", **kw)


# ==== statistics: design / fit / optimize ====
@main.command("design")
@click.argument("case_path", metavar="CASE", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=Path("design.csv"), show_default=True)
@click.option("--alpha", default=None, help="rotatable | face | orthogonal | NUMBER (default: case design.alpha)")
@click.option("--center-points", type=int, default=None, help="default: case design.center_points")
@click.option("--randomize/--standard-order", default=None, help="run order (default: case design.randomize)")
@click.option("--seed", type=int, default=None, help="seed of the run-order permutation")
@friendly
def design_cmd(case_path, out, alpha, center_points, randomize, seed):
    """Build the central composite design of CASE; writes design.csv (standard order unless randomized)."""
    from .case import load_case
    from .doe.design import design_for_case, solver_limit_violation
    from .files import check_output_file, removed_on_error, write_csv_atomic

    case = load_case(case_path)
    check_output_file(out)
    df = design_for_case(case, alpha=alpha, center_points=center_points, randomize=randomize, seed=seed)
    with removed_on_error(out):
        write_csv_atomic(df, out)
    click.echo(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    click.echo(f"wrote {out} ({len(df)} runs)")
    limit = solver_limit_violation(df, case)
    if limit:
        click.echo(f"warning: {limit}; 'run' refuses this design (it can be fitted, not simulated)", err=True)


@main.command("fit")
@click.argument("results", type=click.Path(path_type=Path))
@click.option("--case", "case_path", type=click.Path(path_type=Path), default=None,
              help="case folder or case.toml (default: case.toml beside RESULTS, if any)")
@click.option("--reduce", is_flag=True, help="drop terms with p > 0.05 (hierarchy kept) and refit")
@click.option("--response", default=None, help="response column (default: angle_deg, else angle_mean)")
@click.option("--out-dir", type=click.Path(path_type=Path), default=None,
              help="where anova.csv and model.json go (default: the folder of RESULTS)")
@friendly
def fit_cmd(results, case_path, reduce, response, out_dir):
    """Fit the quadratic response surface to RESULTS; prints the ANOVA, writes anova.csv and model.json."""
    from .files import check_output_dir, check_output_file, removed_on_error
    from .doe.surface import fit_file, print_report, write_fit

    out_dir = Path(results).parent if out_dir is None else out_dir
    check_output_dir(out_dir)
    for name in ("anova.csv", "model.json"):
        check_output_file(out_dir / name)
    model = fit_file(results, case_path, response, reduce)
    print_report(model)
    with removed_on_error(out_dir, out_dir / "anova.csv", out_dir / "model.json"):
        for p in write_fit(model, out_dir):
            click.echo(f"wrote {p}")


@main.command("optimize")
@click.argument("model_path", metavar="MODEL", type=click.Path(path_type=Path))
@click.option("--target", "target_list", type=float, multiple=True, help="target angle, deg (repeatable)")
@click.option("--target-sd", "sd_list", type=float, multiple=True, help="its sd, deg (one per --target)")
@click.option("--targets", "targets_csv", type=click.Path(path_type=Path), default=None,
              help="physical.csv (condition, angle_mean, angle_sd, n)")
@click.option("--out", type=click.Path(path_type=Path), default=Path("solutions.csv"), show_default=True)
@friendly
def optimize_cmd(model_path, target_list, sd_list, targets_csv, out):
    """Solve MODEL for target angles inside the coded bounds [-1, 1]; writes solutions.csv."""
    from .case import Target, load_targets
    from .errors import InputError
    from .files import check_output_file, removed_on_error, write_csv_atomic
    from .doe.optimize import print_solutions, solutions_table, solve_targets
    from .doe.surface import SurfaceModel

    check_output_file(out)
    if bool(target_list) == bool(targets_csv):
        raise InputError("give either --target ANGLE (repeatable) or --targets physical.csv")
    if sd_list and len(sd_list) != len(target_list):
        raise InputError(f"--target-sd given {len(sd_list)} times for {len(target_list)} --target; allowed: one each")
    if targets_csv:
        targets = load_targets(targets_csv)
    else:
        sds = sd_list or (0.0,) * len(target_list)
        targets = [Target(f"target {i + 1}", t, s, 1) for i, (t, s) in enumerate(zip(target_list, sds))]
    sols = solve_targets(SurfaceModel.from_json(model_path), targets)
    print_solutions(sols)
    with removed_on_error(out):
        write_csv_atomic(solutions_table(sols), out)
    click.echo(f"wrote {out}")


# ==== simulation: run ====
@main.command("run")
@click.argument("design", type=click.Path(path_type=Path))
@case_option()
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="output folder (default: beside DESIGN)")
@click.option("--replicates", type=click.IntRange(1, 100), default=None,
              help="simulations per design run (default: case design.replicates)")
@executor_options
@click.option("--no-progress", is_flag=True, help="no progress bar")
@friendly
def run_cmd(design, case_path, out_dir, replicates, workers, executor_kind, scheduler, force, no_progress):
    """Simulate every run of DESIGN (design.csv) in LIGGGHTS; writes OUT/results.csv and OUT/runs/.

    The design is checked whole before any solver starts (docs/data-formats.md, design.csv)."""
    from .case import load_case
    from .doe.design import read_design
    from .files import check_output_dir, check_output_file, removed_on_error
    from .sim.runner import run_design, summarize

    case = load_case(case_path)
    design_df = read_design(design, case)
    out_dir = out_dir or Path(design).resolve().parent
    check_output_dir(out_dir)
    check_output_dir(out_dir / "runs")
    check_output_file(out_dir / "results.csv")
    with removed_on_error(out_dir, keep_files=True), open_executor(executor_kind, workers, scheduler) as ex:
        results = run_design(case, design_df, out_dir, replicates=replicates, executor=ex, force=force,
                             progress=not no_progress)
    s = summarize(results)
    click.echo(f"{s['ok']} of {s['total']} simulations ok, {s['failed']} failed; results: {out_dir / 'results.csv'}")
    for sim_id, reason in s["reasons"].items():
        click.echo(f"  {sim_id}: {reason}", err=True)
    if s["failed"]:
        sys.exit(1)


# ==== measurement: measure / measure-photo ====
def _measurement_settings(case_path):
    from .case import Measurement, load_case

    return load_case(case_path).measurement if case_path else Measurement()


def _echo_groups(summary, key):
    for _, r in summary.iterrows():
        sd = "" if r.get(f"{key}_sd") != r.get(f"{key}_sd") else f" ± {r[f'{key}_sd']:.2f}"
        click.echo(f"  {r.iloc[0]}: {r[f'{key}_mean']:.2f}{sd} deg (n={int(r['n'])})")


@main.command("measure")
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--case", "case_path", type=click.Path(path_type=Path), default=None,
              help="case folder or case.toml whose [measurement] settings to use (default: built-in defaults)")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results.csv"), show_default=True,
              help="results table, one row per run")
@friendly
def measure_cmd(runs, case_path, out):
    """Measure the repose angle of settled heaps in RUNS (run folders or campaign folders).

    Writes heap.json, profile.csv and heap.png into every run folder and one row per run to --out.
    """
    from .measure import heap
    from .measure import particles
    from .errors import MeasureError
    from .files import check_output_file, removed_on_error, write_csv_atomic

    settings = _measurement_settings(case_path)
    check_output_file(out)
    table = particles.measure_runs(runs, settings)
    ok = table[table.status == "ok"]
    if ok.empty:  # nothing measured is a failure, not a table of failures
        first = table.iloc[0]
        raise MeasureError(f"measured 0 of {len(table)} runs; {first['sim_id']}: {first['reason']}")
    with removed_on_error(out):
        write_csv_atomic(table, out)
    click.echo(f"measured {len(ok)} of {len(table)} runs -> {out}")
    for _, r in table[table.status != "ok"].iterrows():
        click.echo(f"  {r['sim_id']}: failed: {r['reason']}", err=True)
    if len(ok):
        _echo_groups(heap.aggregate(ok, by="run_id"), "angle_deg")


@main.command("measure-photo")
@click.argument("photos", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--mm-per-px", type=float, default=None, help="image scale")
@click.option("--reference-mm", type=float, default=None,
              help="true width of the plate (or a bar) under the heap; the scale is found from it")
@click.option("--method", type=click.Choice(["auto", "otsu", "adaptive", "color"]), default="auto",
              show_default=True, help="segmentation; auto = the one whose heap best separates the colours")
@click.option("--case", "case_path", type=click.Path(path_type=Path), default=None,
              help="case whose [measurement] apex/toe fractions to use")
@click.option("--out", type=click.Path(path_type=Path), default=Path("photos.csv"), show_default=True,
              help="one row per photo")
@click.option("--annotate-dir", type=click.Path(path_type=Path), default=None,
              help="where annotated PNGs go (default: <out>_annotated/ beside --out)")
@click.option("--targets", type=click.Path(path_type=Path), default=None,
              help="also write condition, angle_mean, angle_sd, n per folder (a case's physical targets CSV)")
@click.option("--masses", type=click.Path(path_type=Path), default=None,
              help="CSV of photo (file name) or test, mass_g: each heap weighed; adds bulk_density_kg_m3 "
                   "(the mass over the volume the photo's profile implies)")
@friendly
def measure_photo_cmd(photos, mm_per_px, reference_mm, method, case_path, out, annotate_dir, targets, masses):
    """Measure the repose angle in side PHOTOS of physical heaps (files, or folders = one condition each).

    In a condition folder, each subfolder of photos is one test: one heap photographed from several sides,
    averaged into one test (its name goes to the ``test`` column, and n counts tests, not photos).
    """
    from .measure import photos as ph
    from .errors import InputError
    from .files import check_output_dir, check_output_file, read_csv, removed_on_error, write_csv_atomic

    if (mm_per_px is None) == (reference_mm is None):
        raise InputError("give exactly one of --mm-per-px or --reference-mm")
    st = _measurement_settings(case_path)
    ann = annotate_dir or out.with_name(out.stem + "_annotated")
    check_output_file(out)
    check_output_dir(ann)
    if targets:
        check_output_file(targets)
    mass_table = read_csv(masses) if masses else None
    with removed_on_error(out, ann, targets):
        table = ph.measure_photos(photos, mm_per_px=mm_per_px, reference_mm=reference_mm, method=method,
                                  apex_fraction=st.apex_fraction, toe_fraction=st.toe_fraction,
                                  annotate_dir=ann)
        if mass_table is not None:
            table = ph.add_bulk_density(table, mass_table, str(masses))
        summary = ph.summarize(table)
        write_csv_atomic(table, out)
        if targets:
            write_csv_atomic(summary, targets)
    ok = table.status == "ok"
    click.echo(f"measured {int(ok.sum())} of {len(table)} photos -> {out} (annotated: {ann})")
    for _, r in table[~ok].iterrows():
        click.echo(f"  {r['photo']}: failed: {r['reason']}", err=True)
    _echo_groups(summary.rename(columns={"angle_mean": "a_mean", "angle_sd": "a_sd"}), "a")


# ==== chain: calibrate / report ====
@main.command("calibrate")
@click.argument("case_path", metavar="CASE", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="calibration folder (default: out/<case name>)")
@click.option("--replicates", type=click.IntRange(1, 100), default=None,
              help="simulations per design run (default: case design.replicates)")
@click.option("--budget", type=click.IntRange(1, 10_000), default=None,
              help="simulations in all (sequential default; default: the first design's 24 + 2 per target)")
@click.option("--classic", is_flag=True,
              help="the paper's classic CCD (the case's design) with the verification loop instead of the "
                   "sequential default")
@click.option("--verify-replicates", type=click.IntRange(2, 100), default=None,
              help="with --classic: simulations per verification point (default: max(3, replicates))")
@click.option("--max-iterations", type=click.IntRange(1, 20), default=3, show_default=True,
              help="with --classic: verification rounds at most (the verify → refit → re-optimise budget)")
@click.option("--goal-percent", type=click.FloatRange(0, 100, min_open=True), default=None,
              help="also loop until the verification error is under this % of the target (e.g. 3)")
@executor_options
@click.option("--no-progress", is_flag=True, help="no progress bars")
@friendly
def calibrate_cmd(case_path, out_dir, replicates, budget, classic, verify_replicates, max_iterations, goal_percent,
                  workers, executor_kind, scheduler, force, no_progress):
    """The whole chain on CASE: design → run → measure → fit → optimise → verify (closing the loop) → report.

    By default sequential: a 24-run CCD (10 centre points), then runs two at a time where the targets' solution
    sets lie, until each target's verification is inside its standard error or --budget is spent
    (docs/calibration.md).
    Resumable: re-running the same command skips every simulation that is already done and valid.
    """
    import json

    from click.core import ParameterSource
    from rich.console import Console

    from .calibrate import calibrate
    from .case import load_case
    from .doe.sequential import SequentialSettings
    from .errors import InputError
    from .files import check_output_dir, removed_on_error

    ctx = click.get_current_context()
    given = {n for n in ("verify_replicates", "max_iterations")
             if ctx.get_parameter_source(n) not in (None, ParameterSource.DEFAULT)}
    if classic and budget is not None:
        raise InputError(f"--budget {budget} with --classic; allowed: --budget for the sequential default, "
                         f"--max-iterations and --verify-replicates for --classic")
    case = load_case(case_path)
    out_dir = out_dir or Path("out") / case.name
    check_output_dir(out_dir)
    console = Console(stderr=False)
    for name in sorted(given if not classic else ()):
        console.print(f"[yellow]warning:[/] --{name.replace('_', '-')} applies to --classic; the sequential "
                      f"default is bounded by --budget")
    with removed_on_error(out_dir, keep_files=True), open_executor(executor_kind, workers, scheduler) as ex:
        res = calibrate(case, out_dir, replicates=replicates, verify_replicates=verify_replicates,
                        max_iterations=max_iterations, goal_percent=goal_percent, executor=ex, force=force,
                        progress=not no_progress, console=console,
                        strategy="classic" if classic else "sequential",
                        sequential=None if classic else SequentialSettings(budget=budget))
    from .doe.surface import print_report

    print_report(res.model, console)
    console.rule("[bold green]verification")
    for line in json_summary(out_dir):
        console.print(line)
    meta = json.loads((out_dir / "calibration.json").read_text())
    console.print(f"{meta.get('simulations')} simulations ({meta.get('strategy')} strategy)")
    for w in res.warnings:
        console.print(f"[yellow]warning:[/] {w}")
    click.echo(f"report: {res.report}")


def json_summary(folder: Path) -> list[str]:
    import json

    meta = Path(folder) / "calibration.json"
    return json.loads(meta.read_text()).get("summary", []) if meta.is_file() else []


@main.command("report")
@click.argument("folder", type=click.Path(path_type=Path))
@click.option("--out", "out_path", type=click.Path(path_type=Path), default=None,
              help="HTML file (default: FOLDER/report.html)")
@friendly
def report_cmd(folder, out_path):
    """Write the self-contained HTML report (and PNG figures) of a calibration FOLDER."""
    from .files import check_output_file, removed_on_error
    from .report.html import build_report

    out_path = out_path or Path(folder) / "report.html"
    check_output_file(out_path)
    with removed_on_error(out_path, Path(folder) / "figures"):
        click.echo(f"report: {build_report(folder, out_path)}")


# ==== diagnosis: diagnose / synth ====
@main.command("diagnose")
@click.argument("case_dir", type=click.Path(path_type=Path))
@click.option("--physical", "physical", type=click.Path(path_type=Path), default=None,
              help="physical.csv: long (condition, observable, mean, sd, n) or wide angle file [case targets]")
@click.option("--model", "model", type=click.Path(path_type=Path), default=None,
              help="model.json of the angle surface [fitted from the case's ccd_results]; with --budget and no "
                   "--verification, the verification runs where calibrate would put them on it")
@click.option("--verification", "verification", type=click.Path(path_type=Path), default=None,
              help="verification simulations (verify.csv or the paper's Table 5) [case data.verification]")
@click.option("--out-dir", type=click.Path(path_type=Path), default=Path("diagnosis"), show_default=True)
@click.option("--budget", type=click.IntRange(0, 100000), default=0, show_default=True,
              help="simulations to spend on effect signatures (0: gap budget only)")
@click.option("--signatures", "signatures", type=click.Path(path_type=Path), default=None,
              help="signature_runs.csv of an earlier diagnosis (re-used instead of simulating)")
@click.option("--design-runs", "design_runs", type=click.Path(path_type=Path), default=None,
              help="the calibration campaign (`run`'s output folder, or a diagnosis' design_runs.csv): its heaps, "
                   "measured through the photo path, pin the Jacobian of the signature fits (with --budget or --signatures)")
@click.option("--verify-replicates", type=click.IntRange(1, 100), default=2, show_default=True,
              help="simulations per condition of each (re-)verification the budget pays for")
@click.option("--verify-max", type=click.IntRange(0, 100), default=8, show_default=True,
              help="top the verification made here up to this many simulations per condition where they buy "
                   "the structural test power (decided on the SEs alone; 0: never)")
@click.option("--max-cost", type=click.FloatRange(1.0, 1000.0), default=4.0, show_default=True,
              help="re-verify no candidate whose runs would each cost more than this many base runs "
                   "(finer spheres, wider size distributions, slower discharge)")
@click.option("--cross-fit", is_flag=True,
              help="re-verify each condition at a magnitude fitted on the others and half of its own "
                   "observables, judged on the other half (for an effect the drier conditions barely show; "
                   "docs/diagnose.md)")
@click.option("--effects", "effect_names", default=None, metavar="A,B,...",
              help="the candidates to test (comma-separated catalogue names; default: every one that applies "
                   "to the case, docs/diagnose.md)")
@click.option("--second-pass/--no-second-pass", default=True, show_default=True,
              help="re-verify an unconfirmed best candidate once more (its budget is reserved up front)")
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--details", is_flag=True, help="also print the whole conclusion after the verdict")
@where_options
@friendly
def diagnose_cmd(case_dir, physical, model, verification, out_dir, budget, signatures, design_runs,
                 verify_replicates, verify_max, max_cost, cross_fit, effect_names, second_pass, seed, details,
                 workers, executor_kind, scheduler):
    """Diagnose the sim-to-real gap of CASE_DIR: gap budget, effect attribution, gap_report.json + plots.
    Its simulations (--budget) run through the executor `run` uses, resumably (finished runs are kept)."""
    from .case import load_case
    from .diagnosis.campaign import DiagnosisSettings
    from .diagnosis.diagnose import diagnose
    from .diagnosis.effects import get_effect
    from .errors import InputError
    from .files import check_output_dir, removed_on_error

    case = load_case(case_dir)
    check_output_dir(out_dir)
    effects = tuple(get_effect(n.strip()) for n in effect_names.split(",") if n.strip()) if effect_names else ()
    offered = [e.name for e in DiagnosisSettings().candidates(case)]
    for e in effects:
        if e.name not in offered:
            raise InputError(f"--effects = {e.name}; allowed: candidates that apply to {case.name}: {', '.join(offered)}")
    settings = DiagnosisSettings(budget=budget, seed=seed, reps_verify=verify_replicates, verify_max=verify_max,
                                 max_cost=max_cost, cross_fit=cross_fit, effects=effects, second_pass=second_pass)
    # with no simulations (budget 0) a failed diagnosis takes back all it wrote, else only empty folders
    with removed_on_error(out_dir, keep_files=budget > 0), \
            open_executor(executor_kind, workers, scheduler) if budget > 0 else nullcontext() as ex:
        res = diagnose(case, out_dir, physical=physical, model=model, verification=verification,
                       signatures=signatures, design_runs=design_runs, settings=settings, executor=ex,
                       progress=lambda m: click.echo(m, err=True))
    for line in res.verdict.lines():
        click.echo(line)
    if details:
        click.echo("")
        for line in res.report["conclusion"]["text"]:
            click.echo(line)
        att = res.report.get("attribution")
        if att:
            click.echo(f"attribution: {att['verdict']}")
    click.echo(f"details: {res.paths['report']}, {res.paths['html']}" + ("" if details else " (or --details)"))


@main.command("synth")
@click.argument("case_dir", type=click.Path(path_type=Path))
@click.option("--effect", required=True, help="effect to switch on (see effects.py; 'none' for a null case)")
@click.option("--magnitude", type=float, default=0.0, show_default=True)
@click.option("--out", "out", type=click.Path(path_type=Path), required=True)
@click.option("--replicates", type=click.IntRange(1, 100), default=3, show_default=True)
@click.option("--points", type=click.Path(path_type=Path), default=None,
              help="CSV condition,<factor>… of the true base parameters [spread around the centre]")
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--photos-per-heap", type=click.IntRange(1, 12), default=None,
              help="side photos per test heap, 180°/n apart (their mean is the test's value) "
                   "[default: synth.PHOTOS_PER_HEAP, 2: a front and a side view]")
@where_options
@friendly
def synth_cmd(case_dir, effect, magnitude, out, replicates, points, seed, photos_per_heap, workers,
              executor_kind, scheduler):
    """Make a 'physical' dataset of CASE_DIR with an unmodelled effect switched on (truth in truth.json)."""
    from .case import load_case
    from .files import check_output_dir, removed_on_error
    from .synth.withheld import synthesize

    case = load_case(case_dir)
    check_output_dir(out)
    with removed_on_error(out, keep_files=True), open_executor(executor_kind, workers, scheduler) as ex:
        res = synthesize(case, effect, magnitude, out, replicates=replicates, points_path=points,
                         seed=seed, executor=ex, progress=lambda m: click.echo(m, err=True),
                         **({} if photos_per_heap is None else {"photos_per_heap": photos_per_heap}))
    click.echo(f"wrote {res['physical']} (truth in {res['truth']})")


if __name__ == "__main__":  # pragma: no cover
    main()
