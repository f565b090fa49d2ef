"""The ``avatarbake`` command line."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import time
from pathlib import Path

import click

from pipeline import __version__

EXIT_OK, EXIT_STAGE_FAILED, EXIT_USAGE, EXIT_LOCKED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

EPILOG = """\b
Exit codes:
  0    success (or everything up to date)
  1    a stage failed (its name, cause and log are printed; finished upstream results are kept)
  2    bad command line, project file, input or setting, or an output edited by hand (the
       message names the file and the problem; --debug shows the traceback)
  3    another build holds this project's lock
  130  interrupted (Ctrl-C); partial outputs are discarded
"""


class ProjectError(click.ClickException):
    """A bad project file or input: exit code 2, like other usage errors."""

    exit_code = EXIT_USAGE


class Console:
    def __init__(self, verbosity: int, debug: bool = False):
        self.verbosity = verbosity
        self.debug = debug

    def say(self, message: str, level: int = 0, err: bool = True) -> None:
        if self.verbosity >= level:
            click.echo(message, err=err)


def _load(ctx: click.Context):
    from pipeline.config import ConfigError, load_project
    from pipeline.registry import load_stages

    try:
        return load_project(ctx.obj["project"], load_stages())
    except ConfigError as exc:
        raise ProjectError(str(exc)) from None


class ClickReporter:
    """Prints the build as it goes: one line a task, a click progress bar for long work."""

    def __init__(self, console: Console, total_to_run: int):
        self.console = console
        self.total = total_to_run
        self.done = 0
        self.bar = None
        self.current = ""
        interactive = sys.stderr.isatty() and console.verbosity >= 0
        if interactive and total_to_run > 0:
            self.bar = click.progressbar(length=max(total_to_run, 1), label="building",
                                         file=sys.stderr, show_eta=False,
                                         item_show_func=lambda _: self.current)
            self.bar.__enter__()
        self._last_line: dict[str, float] = {}
        self._started: dict[str, float] = {}
        self._state: dict[str, tuple[int, int, str]] = {}

    def _status(self, task: str) -> str:
        """'fit_physics 40% it 4/10, 1m12s left (running 48s)' from the task's last progress."""
        elapsed = time.monotonic() - self._started.get(task, time.monotonic())
        if task not in self._state:
            return f"{task} running {_duration(elapsed)}"
        done, total, label = self._state[task]
        fraction = done / total if total else 1.0
        eta = f", {_duration(elapsed * (1 - fraction) / fraction)} left" if 0 < fraction < 1 else ""
        return f"{task} {100 * fraction:3.0f}% {label}{eta} (running {_duration(elapsed)})".replace("  ", " ")

    def _line(self, text: str, level: int = 0) -> None:
        if self.bar is not None:
            click.echo("\r\033[K", nl=False, err=True)
        self.console.say(text, level)
        if self.bar is not None:
            self.bar.render_progress()

    def plan(self, task, decision):
        pass

    def waiting_for_lock(self, holder: str) -> None:
        self._line(f"waiting for another build to finish ({holder})")

    def started(self, task: str, reason: str) -> None:
        self._line(f"run      {task}  ({reason})")
        self.current = task
        self._started[task] = self._last_line[task] = time.monotonic()

    def progress(self, task: str, done: int, total: int, label: str) -> None:
        self._state[task] = (done, total, label)
        self.current = self._status(task)
        if self.bar is not None:
            self.bar.render_progress()

    def tick(self, running: list[str]) -> None:
        """Without a terminal (a farm's log, CI): a line per running task at least every
        HEARTBEAT_S, with its percent, what it is doing and the time left."""
        if self.bar is not None:
            for task in running[-1:]:
                self.current = self._status(task)
            self.bar.render_progress()
            return
        now = time.monotonic()
        for task in running:
            if now - self._last_line.get(task, now) >= HEARTBEAT_S:
                self._last_line[task] = now
                self.console.say(f"         {self._status(task)}", 0)

    def finished(self, outcome) -> None:
        if outcome.status == "failed":
            self._line(f"FAILED   {outcome.task} after {outcome.wall_s:.1f}s: {outcome.error}", -1)
            if outcome.bad_input and outcome.log and not self.console.debug:
                self._line(f"         (a problem with the input or settings; the traceback is in {outcome.log}, "
                           f"or run with --debug)", -1)
            elif outcome.log:
                tail = _tail(Path(outcome.log), 15)
                if tail:
                    self._line("         last lines of " + outcome.log + ":\n" + tail, -1)
        elif outcome.status == "skipped":
            self._line(f"skipped  {outcome.task} ({outcome.reason})")
        elif outcome.action == "run":
            self._line(f"done     {outcome.task} in {outcome.wall_s:.1f}s")
        elif outcome.action == "restore":
            self._line(f"restored {outcome.task} ({outcome.reason})", 0)
        else:
            self._line(f"ok       {outcome.task} (up to date)", 1)
        if outcome.action == "run" or outcome.status != "ok":
            self.done += 1
            if self.bar is not None:
                self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


HEARTBEAT_S = 10.0


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


def _tail(path: Path, lines: int) -> str:
    try:
        return "\n".join("         | " + l for l in path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


@click.group(epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="avatarbake")
@click.option("-p", "--project", "project", type=click.Path(path_type=Path),
              default=Path("avatarbake.toml"), show_default=True,
              help="Project file (or its folder).")
@click.option("-v", "--verbose", count=True, help="More output (-vv for everything).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors and the final line.")
@click.option("--debug", is_flag=True,
              help="Show tracebacks: a failed stage's log tail also when its input or settings were at fault.")
@click.pass_context
def main(ctx: click.Context, project: Path, verbose: int, quiet: bool, debug: bool) -> None:
    """avatarbake: a make-style pipeline from a multi-view capture of a clothed person to USD
    assets and physically simulated garment bakes.

    A project file (avatarbake.toml) names the capture, each stage's parameters and the
    motions to bake. `avatarbake build` runs exactly the stages whose inputs, parameters or
    version changed (keyed on content, not timestamps) and publishes their outputs atomically
    under the project's `out` folder.
    """
    ctx.ensure_object(dict)
    ctx.obj["project"] = project
    ctx.obj["console"] = Console(-1 if quiet else verbose, debug=debug)


def verbosity_options(fn):
    """-v/-q also after the subcommand (`avatarbake build -q`), as users type them."""
    def set_verbose(ctx, _param, value):
        if value:
            ctx.obj["console"].verbosity = max(ctx.obj["console"].verbosity, 0) + value
        return value

    def set_quiet(ctx, _param, value):
        if value:
            ctx.obj["console"].verbosity = -1
        return value

    fn = click.option("-v", "--verbose", count=True, expose_value=False, callback=set_verbose,
                      help="More output (-vv for everything).")(fn)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=set_quiet,
                        help="Only errors and the final line.")(fn)


@main.command()
@verbosity_options
@click.argument("targets", nargs=-1)
@click.option("-j", "--jobs", default=1, show_default=True, type=click.IntRange(1, 256),
              help="Independent stages run in parallel, one process each.")
@click.option("-n", "--dry-run", is_flag=True, help="Print the plan with one reason per stage; run nothing.")
@click.option("--force", "force", multiple=True, metavar="STAGE",
              help="Rebuild this stage (or task, e.g. 'bake[walk]') even if up to date. Repeatable.")
@click.option("--wait", "wait_s", default=0.0, show_default=True, type=float,
              help="Seconds to wait for another build of this project to finish before giving up.")
@click.option("-k", "--keep-going", is_flag=True, help="After a failure, go on with stages that do not depend on it.")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True,
              help="Where stages run: 'local' = one process per stage on this machine; 'dask' = "
                   "a Dask cluster (--scheduler), or a local Dask cluster of -j workers.")
@click.option("--scheduler", metavar="tcp://HOST:PORT", default=None,
              help="Dask scheduler address (with --executor dask). out/ must be on storage "
                   "every worker sees at the same path.")
@click.option("--scheduler-file", type=click.Path(path_type=Path), default=None,
              help="Dask scheduler file, instead of --scheduler.")
@click.option("--discard-edits", is_flag=True,
              help="Replace published outputs that were changed by hand (they are moved to "
                   "out/.avatarbake/discarded/ first). Without it, such a change stops the build.")
@click.pass_context
def build(ctx, targets, jobs, dry_run, force, wait_s, keep_going, executor, scheduler, scheduler_file,
          discard_edits):
    """Build TARGETS (stage or task names; default: everything) and what they need.

    A published output changed by hand stops the build before anything runs: keep USD edits in
    the project's overrides/asset.usda (sublayered strongest, never written by a build), or pass
    --discard-edits."""
    _run_build(ctx, list(targets), jobs, dry_run, force, wait_s, keep_going, executor, scheduler,
               scheduler_file, discard_edits=discard_edits)


def executor_options(fn):
    fn = click.option("--scheduler-file", type=click.Path(path_type=Path), default=None,
                      help="Dask scheduler file, instead of --scheduler.")(fn)
    fn = click.option("--scheduler", metavar="tcp://HOST:PORT", default=None,
                      help="Dask scheduler address (with --executor dask).")(fn)
    fn = click.option("--executor", type=click.Choice(["local", "dask"]), default="local", show_default=True,
                      help="'local' processes, or 'dask' (a cluster via --scheduler, else a local one).")(fn)
    return click.option("-j", "--jobs", default=1, show_default=True, type=click.IntRange(1, 256),
                        help="Parallel stages (local) or local Dask workers.")(fn)


def _chosen_motions(project, motions) -> list[str]:
    """The [[motion]] names asked for (all of them when none is), refusing unknown ones."""
    names = [m["name"] for m in project.motions]
    unknown = [m for m in motions if m not in names]
    if unknown:
        raise ProjectError(f"{project.file}: no [[motion]] named {', '.join(unknown)} (motions: {', '.join(names)})")
    return list(motions) or names


@main.command("bake-batch")
@verbosity_options
@click.argument("motions", nargs=-1)
@executor_options
@click.pass_context
def bake_batch(ctx, motions, jobs, executor, scheduler, scheduler_file):
    """Bake (and render, where the project renders) MOTIONS — default: every [[motion]].

    One bake + render per motion, fanned out over the executor's workers. Motions added to the
    project file later build on their own: the ones already baked are up to date.
    """
    project = _load(ctx)
    chosen = _chosen_motions(project, motions)
    targets = [f"bake[{m}]" for m in chosen]
    if "render" in project.stages:
        targets += [f"render[{m}]" for m in chosen]
    _run_build(ctx, targets, jobs, False, (), 0.0, True, executor, scheduler, scheduler_file)


@main.command()
@verbosity_options
@click.option("--param", "params", multiple=True, metavar="NAME=V1,V2,...", required=True,
              help="A GarmentMaterial field and its values, e.g. youngs_modulus=1e5,3e5,1e6. "
                   "Repeat for a grid over several fields.")
@click.option("--motion", default="capture:test", show_default=True, help="Body motion source.")
@click.option("--frames", default=4, show_default=True, type=click.IntRange(2), help="Frames of the motion.")
@click.option("--dx", default=0.04, show_default=True, type=float, help="Grid spacing [m].")
@click.option("--substeps", default=20, show_default=True, type=click.IntRange(1))
@click.option("--device", default="cpu", show_default=True)
@click.option("--batch-size", default=4, show_default=True, type=click.IntRange(1),
              help="Variants simulated together in one batched launch (one task).")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
              help="JSON file to write (default: <out>/sweeps/sweep.json).")
@executor_options
@click.pass_context
def sweep(ctx, params, motion, frames, dx, substeps, device, batch_size, output, jobs, executor,
          scheduler, scheduler_file):
    """Simulate a grid of material variants of the project's garment, spread over workers.

    Each batch of --batch-size variants is one batched simulation; batches run one per worker
    (with --executor dask, on the cluster; with a GPU device, one GPU per task).
    """
    values = {}
    for item in params:
        name, _, raw = item.partition("=")
        try:
            values[name.strip()] = [float(v) for v in raw.split(",") if v.strip()]
        except ValueError:
            raise click.BadParameter(f"{item!r}: values must be numbers", param_hint="--param") from None
        if not values[name.strip()]:
            raise click.BadParameter(f"{item!r}: no values", param_hint="--param")
    import warp

    warp.config.quiet = True          # Warp's module-load lines would bury the progress bar
    from solver.mpm import GarmentMaterial

    known = set(GarmentMaterial.__dataclass_fields__)
    for name in values:
        if name not in known:
            raise click.BadParameter(f"unknown material field {name!r} (fields: {', '.join(sorted(known))})",
                                     param_hint="--param")
        for value in values[name]:
            try:
                GarmentMaterial(**{name: value})
            except (ValueError, TypeError) as exc:
                raise click.BadParameter(f"{name}={value:g}: {exc}", param_hint="--param") from None
    _run_build(ctx, ["ingest"], 1, False, (), 0.0, False, "local", None, None)
    from stages import sweep as sweeps

    project = _load(ctx)
    scene = sweeps.scene_from_ingest(project.out / "ingest", motion, frames)
    variants = sweeps.grid(**values)
    client = None
    dask_executor = None
    if executor == "dask":
        from pipeline.executors import DaskExecutor

        try:
            dask_executor = DaskExecutor(scheduler, str(scheduler_file) if scheduler_file else None, jobs)
        except (ConnectionError, RuntimeError) as exc:
            raise ProjectError(str(exc)) from None
        client = dask_executor.client
    label = f"sweep: {len(variants)} variants"
    try:
        with click.progressbar(length=-(-len(variants) // batch_size), label=label, file=sys.stderr) as bar:
            record = sweeps.run_sweep(scene, variants, dx, substeps, device, batch_size, client,
                                      progress=lambda done, total: bar.update(1))
    finally:
        if dask_executor is not None:
            dask_executor.shutdown()
    record.update(motion=motion, frames=frames, dx=dx, substeps=substeps)
    output = output or project.out / "sweeps" / "sweep.json"
    output.parent.mkdir(parents=True, exist_ok=True)
    sweeps.write_json(output, record)
    click.echo(f"{len(variants)} variants in {record['batches']} batch(es), {record['wall_s']:.1f}s; wrote {output}")


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send file descriptor 1 (and sys.stdout) to stderr until the block ends."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


@main.command()
@verbosity_options
@click.option("--json", "as_json", is_flag=True, help='Print {"cases": [...], "success_rate": ...} on stdout.')
@click.option("--case", "cases", multiple=True, help="Run only this case (repeatable).")
@click.option("--scale", type=click.Choice(["ci", "full"]), default="ci", show_default=True,
              help="'ci': small scenes and short runs; 'full': bigger garments, 1000-frame runs.")
@click.option("--device", default="cpu", show_default=True)
@click.pass_context
def stress(ctx, as_json, cases, scale, device):
    """Run the hard-case stability suite (no project needed) and print each case's outcome.

    Exit code 1 when any case fails; every failure names its frame and reason.
    """
    # --json: stdout carries the JSON alone; whatever else prints meanwhile (Warp's start-up
    # lines, from Python or from its C library) goes to stderr
    quiet_stdout = _stdout_to_stderr() if as_json else contextlib.nullcontext()
    with quiet_stdout, click.progressbar(length=1000, label="stress suite", file=sys.stderr) as bar:
        import warp

        warp.config.quiet = True
        from stages.stress import CASES, run_stress_suite

        unknown = [c for c in cases if c not in CASES]
        if unknown:
            raise click.BadParameter(f"unknown case {unknown[0]!r}; known: {', '.join(CASES)}", param_hint="--case")

        last = [0]

        def progress(done, total, label=""):
            step = int(1000 * done / max(total, 1))
            bar.update(step - last[0])
            last[0] = step

        record = run_stress_suite(cases=list(cases) or None, device=device, scale=scale, progress=progress)
    if as_json:
        click.echo(json.dumps(record, indent=2, default=float))
    else:
        for case in record["cases"]:
            outcome = "ok" if case["ok"] else f"FAILED at frame {case['failed_frame']}: {case['reason']}"
            click.echo(f"{case['name']:28s} {case['frames']:5d} frames  {outcome}")
        click.echo(f"success rate {100 * record['success_rate']:.1f} %")
    if record["success_rate"] < 1.0:
        ctx.exit(EXIT_STAGE_FAILED)


@main.command()
@verbosity_options
@click.option("-j", "--jobs", default=1, show_default=True, type=click.IntRange(1, 256))
@click.pass_context
def report(ctx, jobs):
    """Build everything the report needs, then the report; print where it is."""
    project = _load(ctx)
    if "report" not in project.stages:
        raise ProjectError(f"{project.file}: this project has no report stage")
    _run_build(ctx, ["report"], jobs, False, (), 0.0, False, "local", None, None)
    click.echo(f"report: {project.out / 'report' / 'index.html'}")


def _run_build(ctx, targets, jobs, dry_run, force, wait_s, keep_going, executor, scheduler, scheduler_file,
               discard_edits=False):
    from pipeline.config import ConfigError
    from pipeline.engine import EditedOutputs, Engine
    from pipeline.executors import LocalExecutor
    from pipeline.lock import LockHeld
    from pipeline.store import StoreError

    console: Console = ctx.obj["console"]
    project = _load(ctx)
    try:
        engine = Engine(project, executor=None)
        for name in force:
            if not any(name in (t.name, t.stage) for t in engine.tasks.values()):
                raise click.BadParameter(f"no stage or task named {name!r}", param_hint="--force")
        plan = engine.dry_run(targets, force, discard_edits=discard_edits)
    except ConfigError as exc:
        raise ProjectError(str(exc)) from None
    if dry_run:
        width = max((len(n) for n in plan), default=0)
        for name, decision in plan.items():
            click.echo(f"{decision.action:8s} {name:{width}s}  {decision.reason}")
        todo = sum(d.action in ("run", "pending") for d in plan.values())
        click.echo(f"{todo} of {len(plan)} stages would run" if todo else
                   f"everything is up to date ({len(plan)} stages)")
        return
    if any(d.action == "edited" for d in plan.values()):
        raise ProjectError(str(EditedOutputs(project, engine.edited_outputs(targets))))
    if all(d.action == "skip" for d in plan.values()):
        console.say(f"everything is up to date ({len(plan)} stages); nothing to do", -1, err=False)
        return
    to_run = sum(d.action in ("run", "pending") for d in plan.values())
    reporter = ClickReporter(console, to_run)
    if executor == "dask":
        from pipeline.executors import DaskExecutor

        try:
            engine.executor = DaskExecutor(scheduler, str(scheduler_file) if scheduler_file else None, jobs)
        except (ConnectionError, RuntimeError) as exc:
            reporter.close()
            raise ProjectError(str(exc)) from None
    else:
        engine.executor = LocalExecutor(jobs)
    engine.reporter = reporter
    try:
        result = engine.build(targets, force, lock_wait_s=wait_s, keep_going=keep_going, discard_edits=discard_edits)
    except LockHeld as exc:
        reporter.close()
        console.say(f"Error: {exc}", -1)
        ctx.exit(EXIT_LOCKED)
    except KeyboardInterrupt:
        reporter.close()
        console.say("interrupted: running stages stopped, their partial outputs discarded", -1)
        ctx.exit(EXIT_INTERRUPTED)
    except (ConfigError, StoreError, EditedOutputs) as exc:
        reporter.close()
        raise ProjectError(str(exc)) from None
    finally:
        engine.executor.shutdown()
    reporter.close()
    ran = len(result.ran)
    if result.failed:
        names = ", ".join(o.task for o in result.failed)
        console.say(f"build failed in {result.wall_s:.1f}s: {names} "
                    f"(ran {ran}; log: {result.log_file})", -1)
        ctx.exit(EXIT_USAGE if all(o.bad_input for o in result.failed) else EXIT_STAGE_FAILED)
    console.say(f"built {ran} stage(s) in {result.wall_s:.1f}s; outputs in {project.out} "
                f"(log: {result.log_file})", -1, err=False)


@main.command()
@click.pass_context
def status(ctx):
    """Show every stage: up to date, or why it would run.

    Exits 0 when everything is up to date and 1 when something would run (like `make -q`)."""
    from pipeline.engine import Engine

    project = _load(ctx)
    plan = Engine(project).dry_run()
    width = max((len(n) for n in plan), default=0)
    for name, decision in plan.items():
        state = "up to date" if decision.action == "skip" else f"{decision.action}: {decision.reason}"
        click.echo(f"{name:{width}s}  {state}")
    if any(decision.action != "skip" for decision in plan.values()):
        ctx.exit(1)


@main.command()
@click.pass_context
def verify(ctx):
    """Check every published output and cache entry by content against its recorded digest.

    Reads every byte (builds trust size, mtime and inode; this does not). Exits 1 when any file
    is missing or differs, naming each. A damaged cache entry is never restored by a build; a
    changed published output stops the next build (see build --discard-edits)."""
    from pipeline.engine import Engine

    project = _load(ctx)
    t0 = time.perf_counter()
    problems, counts = Engine(project).verify()
    wall = time.perf_counter() - t0
    for line in problems:
        click.echo(line)
    summary = (f"{counts['outputs']} outputs and {counts['cache_entries']} cache entries, {counts['files']} files, "
               f"{counts['bytes'] / 1e6:.1f} MB hashed in {wall:.1f} s")
    if problems:
        click.echo(f"{len(problems)} problem(s) in {summary}", err=True)
        ctx.exit(1)
    click.echo(f"ok: {summary}")


@main.command()
@verbosity_options
@click.argument("motions", nargs=-1)
@click.option("--out", "dest", required=True, type=click.Path(path_type=Path),
              help="The folder to write (it is replaced only with --force).")
@click.option("--usdz", is_flag=True, help="Also pack the asset and each shot into a .usdz inside the folder.")
@click.option("--force", is_flag=True, help="Replace the folder if it exists.")
@click.pass_context
def package(ctx, motions, dest, usdz, force):
    """Write a self-contained hand-off folder: asset.usda and the shots of MOTIONS (default: every
    [[motion]]), with every layer, clip and asset they compose copied inside it, every path
    relative, and the GarmentPhysicsAPI schema plugin in plugin/. It opens after being moved
    anywhere; in a DCC, put its plugin/ folder on PXR_PLUGINPATH_NAME. Builds nothing: the
    asset and shots must be up to date (avatarbake build)."""
    from pipeline.config import ConfigError
    from pipeline.engine import Engine

    project = _load(ctx)
    chosen = _chosen_motions(project, motions)
    targets = ["asset"] + [f"bake[{m}]" for m in chosen]
    try:
        plan = Engine(project).dry_run(targets)
    except ConfigError as exc:
        raise ProjectError(str(exc)) from None
    stale = [name for name in targets if plan[name].action != "skip"]
    if stale:
        raise ProjectError(f"{', '.join(stale)} not up to date ({plan[stale[0]].reason}): run "
                           f"avatarbake -p {project.file} build {' '.join(stale)} first")
    dest = dest.resolve()
    if dest == project.out or dest.is_relative_to(project.out) or project.out.is_relative_to(dest):
        raise ProjectError(f"--out {dest} overlaps the build folder {project.out}: choose a folder apart from it")
    if dest.exists() and not force:
        raise ProjectError(f"--out {dest} exists: pass --force to replace it")
    entries = [project.out / "asset" / "asset.usda"] + [project.out / "bake" / m / "shot.usda" for m in chosen]
    from usd_io.package import PackageError, write_package

    try:
        copied = write_package(entries, project.out, dest, usdz=usdz, title=f"avatarbake package of {project.name}")
    except PackageError as exc:
        raise ProjectError(str(exc)) from None
    ctx.obj["console"].say(f"packaged {copied} files into {dest}: "
                           f"{', '.join(str(e.relative_to(project.out)) for e in entries)}{' (+ .usdz)' if usdz else ''}",
                           -1, err=False)




@main.command("blender-import")
@click.argument("shot", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--blend", required=True, type=click.Path(dir_okay=False, path_type=Path), help="The .blend to write.")
@click.option("--blender-python", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Python with bpy 4.5 (default: $AVATARBAKE_BLENDER_PYTHON, else .venv-blender/bin/python).")
def blender_import_command(shot, blend, blender_python):
    """Import SHOT (a shot.usda or asset.usda) into a new .blend with what Blender's USD importer
    drops: the stage's fps and frame range, a point cloud per Gaussian splat prim (position,
    scale, rotation, opacity, colour attributes) and the garment's GarmentPhysicsAPI values as
    custom properties of its object."""
    from usd_io.dcc import BlenderImportError, blender_import

    try:
        report = blender_import(shot, blend, blender_python)
    except BlenderImportError as exc:
        raise ProjectError(str(exc)) from None
    splats = ", ".join(f"{part} {info['points']} points" for part, info in report["splats"].items()) or "no splats"
    click.echo(f"wrote {report['blend']}: {report['fps']:g} fps, frames {report['frame_start']}-{report['frame_end']}, "
               f"{splats}, {len(report['garment_properties'] or {})} physics properties on the garment")


@main.command("validate")
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--as-consumer", is_flag=True,
              help="Validate as an application without avatarbake's schema plugin sees the files (a DCC "
                   "whose PXR_PLUGINPATH_NAME does not name schemas/): applied schemas it cannot see are errors.")
@click.option("--shot-range", nargs=2, type=float, default=None, metavar="START END",
              help="Time codes the time samples must cover (default: each layer's own start and end).")
@click.pass_context
def validate_usd(ctx, paths, as_consumer, shot_range):
    """Validate USD files: every registered UsdValidation validator plus avatarbake's own checks
    (skinning, extents, splats, time-sample coverage, NaN, applied but unregistered schemas).

    Prints each issue with its prim; exits 1 when any file has an error (like usdchecker), 2
    when a file cannot be opened."""
    if as_consumer and os.environ.get("AVATARBAKE_SCHEMA_PLUGIN") != "off":
        # USD builds its schema registry once a process: a fresh one without the plugin
        import subprocess

        env = dict(os.environ, AVATARBAKE_SCHEMA_PLUGIN="off")
        argv = [sys.executable, "-m", "pipeline.cli", "validate", *map(str, paths)]
        if shot_range:
            argv += ["--shot-range", *map(str, shot_range)]
        ctx.exit(subprocess.run(argv, env=env).returncode)
    import usd_io

    worst = 0
    for path in paths:
        if not path.is_file():
            click.echo(f"{path}: no such file", err=True)
            worst = max(worst, EXIT_USAGE)
            continue
        try:
            issues = usd_io.validate(path, shot_range=tuple(shot_range) if shot_range else None)
        except Exception as exc:  # noqa: BLE001 - USD's own errors for unreadable layers
            click.echo(f"{path}: cannot be opened as USD: {exc}", err=True)
            worst = max(worst, EXIT_USAGE)
            continue
        errors = [i for i in issues if i.is_error]
        for issue in issues:
            click.echo(f"{path}: {issue}")
        click.echo(f"{path}: {'FAILED' if errors else 'ok'} ({len(errors)} error(s), {len(issues) - len(errors)} warning(s))"
                   + (" as an application without the schema plugin sees it"
                      if os.environ.get("AVATARBAKE_SCHEMA_PLUGIN") == "off" else ""))
        if errors:
            worst = max(worst, EXIT_STAGE_FAILED)
    ctx.exit(worst)


@main.command()
@click.option("--format", "fmt", type=click.Choice(["dot", "mermaid"]), default="dot", show_default=True)
@click.pass_context
def graph(ctx, fmt):
    """Print the stage graph as Graphviz DOT or Mermaid."""
    from pipeline.plan import expand

    tasks = expand(_load(ctx))
    if fmt == "dot":
        click.echo("digraph avatarbake {\n  rankdir=LR;\n  node [shape=box];")
        for name, task in tasks.items():
            click.echo(f'  "{name}";')
            for up in task.upstream.values():
                click.echo(f'  "{up}" -> "{name}";')
        click.echo("}")
    else:
        ids = {name: f"n{i}" for i, name in enumerate(tasks)}
        click.echo("graph LR")
        for name, task in tasks.items():
            click.echo(f'  {ids[name]}["{name}"]')
            for up in task.upstream.values():
                click.echo(f"  {ids[up]} --> {ids[name]}")


@main.command()
@click.argument("stages", nargs=-1)
@click.option("--cache", "prune_cache", is_flag=True,
              help="Also delete cached results not currently published (frees disk).")
@click.option("--all", "everything", is_flag=True, help="Delete the whole build folder's avatarbake content.")
@click.pass_context
def clean(ctx, stages, prune_cache, everything):
    """Delete published outputs of STAGES (default: all) and optionally the cache."""
    from pipeline.lock import BuildLock, LockHeld
    from pipeline.plan import expand
    from pipeline.store import Store, read_manifest, task_slug
    from pipeline.digest import StatCache

    project = _load(ctx)
    tasks = expand(project)
    lock = BuildLock(project.state_dir)
    try:
        lock.acquire(0)
    except LockHeld as exc:
        ctx.obj["console"].say(f"Error: {exc}", -1)
        ctx.exit(EXIT_LOCKED)
    try:
        chosen = [t for t in tasks.values() if not stages or t.name in stages or t.stage in stages]
        removed = 0
        for task in chosen:
            if read_manifest(task.publish) is not None:   # only folders we published
                shutil.rmtree(task.publish)
                removed += 1
        click.echo(f"removed {removed} published output folder(s)")
        store = Store(project.out, StatCache(None))
        if everything:
            shutil.rmtree(store.root, ignore_errors=True)
            click.echo("removed the cache")
        elif prune_cache:
            keep = {}
            for task in tasks.values():
                manifest = read_manifest(task.publish)
                if manifest:
                    keep[task_slug(task.name)] = manifest["key"]
            click.echo(f"removed {store.prune(keep)} cache entr(y/ies)")
    finally:
        lock.release()


@main.command("check-capture")
@click.argument("path", type=click.Path(path_type=Path))
@click.pass_context
def check_capture(ctx, path):
    """Validate a capture folder (the same checks as the ingest stage). Exit 0 when valid."""
    from stages.capture.format import validate_capture

    problems = validate_capture(path)
    for problem in problems:
        click.echo(f"error: {problem}", err=True)
    if problems:
        click.echo(f"{path}: {len(problems)} problem(s)", err=True)
        ctx.exit(EXIT_USAGE)
    click.echo(f"{path}: valid capture")


@main.command("stages")
@click.pass_context
def list_stages(ctx):
    """List the stages, their parameters and defaults (the keys avatarbake.toml accepts)."""
    import dataclasses

    from pipeline.registry import load_stages
    from pipeline.stage import type_name

    for name, cls in load_stages().items():
        fan = " (one per [[motion]])" if cls.fan_out else ""
        click.echo(f"[{cls.table()}]  stage {name} v{cls.version}{fan}: {cls.description}")
        for f in dataclasses.fields(cls.Params):
            default = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else "required")
            import typing
            hint = typing.get_type_hints(cls.Params)[f.name]
            doc = f.metadata.get("help", "")
            click.echo(f"    {f.name} = {json.dumps(default)}  ({type_name(hint)}) {doc}")


if __name__ == "__main__":
    main()
