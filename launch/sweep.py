"""Runs a grid of tasks x agents x seeds with submitit, on this machine or on Slurm.

  python launch/sweep.py --config=configs/walker.py --tasks=walker-walk,walker-run \
      --agents=gac,sac --seeds=0-4 --root=runs/walker-grid --executor=local [--config.x=...]

Each run is one job: a trainer and an evaluator following its workdir <root>/<task>/<agent>/seed<s>.
Rerunning the same sweep skips finished runs and resumes the others from their checkpoints; a
root whose runs were made with another config is refused (--allow_config_change resumes them).
Arguments of the form --config.<field>=<value> are passed to every trainer.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from typing import TYPE_CHECKING

from absl import flags, logging

from gac_dmc.cli import (error_text, one_line_flags_parser, parse_seeds, run_app,
                         refuse_repeated_tuple_overrides, unknown_field_message)
from gac_dmc.config import ConfigError, read_saved, require_config_file, validate
from gac_dmc.envs import published_task
from gac_dmc.metrics import RowsError
from gac_dmc.run_status import run_status
from gac_dmc.slurm_queue import (QueueError, job_comment, queued_runs, record_jobs,
                                  submission_lock)
from gac_dmc.workdir import RunPaths, config_changes, describe_changes, run_folder

if TYPE_CHECKING:
    import submitit

    from gac_dmc.run_job import TrainAndEvaluate

_CONFIG = flags.DEFINE_string("config", "configs/base.py", "Config file (as for gac_dmc.train).")
_TASKS = flags.DEFINE_list("tasks", None, "Comma-separated suite tasks, e.g. walker-walk,walker-run.")
_AGENTS = flags.DEFINE_list("agents", ["gac"], "Comma-separated agents.")
_SEEDS = flags.DEFINE_string("seeds", "0", "Seeds: a range 0-4, a list 0,2,7, or both 0-2,9.")
_ROOT = flags.DEFINE_string("root", None, "Sweep folder; runs go to <root>/<task>/<agent>/seed<s>.")
_EXECUTOR = flags.DEFINE_enum("executor", "local", ["local", "slurm"], "Where jobs run.")
_DRY_RUN = flags.DEFINE_bool("dry_run", False, "Print the grid, commands and workdirs; run nothing.")
_ALLOW_CHANGE = flags.DEFINE_bool(
    "allow_config_change", False, "Resume runs whose config.json differs from the grid's config "
    "(each trainer gets --allow_config_change and logs the change in config_changes.jsonl).")
_MAX_PARALLEL = flags.DEFINE_integer(
    "max_parallel", None, "Local: jobs at once (default: one per CPU core of this machine).",
    lower_bound=1)
_THREADS = flags.DEFINE_integer("threads_per_run", 1, "torch threads of each trainer (0: the "
                                "trainer's own choice).", lower_bound=0)
_EVAL_FLAGS = flags.DEFINE_string(
    "eval_flags", "--num_episodes=10", "Flags of each run's gac_dmc.evaluate (videos: its default).")
_TIME_MIN = flags.DEFINE_float(
    "time_min", 24 * 60, "Job time limit in minutes; at the limit a job saves and is requeued.")
_SIGNAL_DELAY = flags.DEFINE_integer(
    "signal_delay_s", 120, "Seconds before the time limit at which a job is told to save (USR2): "
    "the trainer's checkpoint must be written within them, less 20 s to requeue.")
_MAX_REQUEUES = flags.DEFINE_integer(
    "max_requeues", 10, "How many times submitit requeues a job that reached its time limit; "
    "then rerun the sweep.")
_PARTITION = flags.DEFINE_string("partition", None, "Slurm partition.")
_ACCOUNT = flags.DEFINE_string("account", None, "Slurm account.")
_QOS = flags.DEFINE_string("qos", None, "Slurm quality of service.")
_CONSTRAINT = flags.DEFINE_string("constraint", None, "Slurm node features, e.g. 'a100|h100'.")
_SBATCH = flags.DEFINE_multi_string(
    "sbatch", [], "Any other sbatch option as name=value (repeat the flag), e.g. "
    "--sbatch=reservation=rl --sbatch=exclude=node7; written as #SBATCH --name=value.")
_CPUS = flags.DEFINE_integer("cpus_per_task", 2, "Slurm CPUs per job (trainer + evaluator).",
                             lower_bound=1)
_GPUS = flags.DEFINE_integer("gpus_per_node", 0, "Slurm GPUs per job.", lower_bound=0)
_MEM_GB = flags.DEFINE_float("mem_gb", 8, "Slurm memory per job in GB.")
_ARRAY_PARALLELISM = flags.DEFINE_integer("array_parallelism", 64, "Slurm jobs running at once.",
                                          lower_bound=1)
_SETUP = flags.DEFINE_multi_string(
    "slurm_setup", [], "Shell lines run before each Slurm job, e.g. 'source .venv/bin/activate'.")

_RESERVED = ("--config.task=", "--config.agent.name=", "--config.seed=")
# A job spends at most a tenth of its allocation in the warning window.
_TIME_PER_SIGNAL_DELAY = 10
_MIN_SIGNAL_DELAY_S = 30


@dataclasses.dataclass(frozen=True)
class Run:
    task: str
    agent: str
    seed: int
    workdir: str
    train_command: tuple[str, ...]
    eval_command: tuple[str, ...]


def load_config(config_file: str, overrides: list[str]):
    """The config exactly as gac_dmc.train will see it, parsed by the same ml_collections flag."""
    from ml_collections import config_flags

    require_config_file("config", config_file)
    argv = ["sweep", f"--config={config_file}", *overrides]
    values = flags.FlagValues()
    # sys_argv: ml_collections registers the override flags from it, not from the parsed list.
    config_flags.DEFINE_config_file("config", None, flag_values=values, sys_argv=argv)
    try:
        values(argv)
        refuse_repeated_tuple_overrides(argv, values)
    except (AttributeError, KeyError) as e:
        raise ConfigError(unknown_field_message(e)) from None
    except (flags.Error, ValueError, TypeError, OSError) as e:
        raise ConfigError(f"bad config or override: {error_text(e)}") from None
    return values.config


def eval_flag_words(eval_flags: str) -> list[str]:
    """--eval_flags as the words of a command line, or a ConfigError saying why it is not one."""
    try:
        return shlex.split(eval_flags)
    except ValueError as e:
        raise ConfigError(f"--eval_flags={eval_flags!r} is not a command line: {e}") from None


def check_eval_flags(eval_flags: str, words: list[str]) -> None:
    """The evaluators' flags (`words` of eval_flags) checked by the evaluator itself, before any
    job starts: a bad one would otherwise end each job only after its trainer had run to the end."""
    taken = [w for w in words if w.lstrip("-").partition("=")[0] in
             ("workdir", "checkpoint", "output_dir", "wait_for_run", "once")]
    if taken:
        raise ConfigError(f"--eval_flags={eval_flags!r}: {taken[0]} is the sweep's to set (each "
                          "job's evaluator follows its own run folder); drop it")
    proc = subprocess.run([sys.executable, "-m", "gac_dmc.evaluate", *words, "--wait_for_run",
                           "--check_flags"], capture_output=True, text=True)
    if proc.returncode:
        problem = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        raise ConfigError(f"--eval_flags={eval_flags!r}: "
                          f"{problem.removeprefix('gac_dmc.evaluate: error: ')}")


def refuse_other_configs(runs: list[Run], configs: list) -> None:
    """Run folders that hold runs of another config are not this grid's runs: a sweep with a
    changed override and the same --root would count them as finished, or their trainers refuse
    them. Named in one line: the first with its differences, and how many more there are."""
    others = []
    for run, config in zip(runs, configs):
        paths = RunPaths(run.workdir)
        if os.path.exists(paths.config):
            changed = config_changes(config, read_saved(paths.config))
            if changed:
                others.append(f"{run.workdir} ({describe_changes(changed)})")
    if others:
        which = (f"{others[0]} holds a run" if len(others) == 1 else
                 f"{len(others)} run folders, first {others[0]}, hold runs")
        raise ConfigError(f"{which} of another config; sweep with the settings they ran with, "
                          "into another --root, or with --allow_config_change to resume them "
                          "with this config")


def _distinct(flag: str, what: str, keys: list[str], values: list[str]) -> None:
    """Two runs of one grid in one folder would fight over its lock, or split a task's results
    between its two spellings."""
    if not values:
        raise ConfigError(f"{flag} is empty; name at least one {what}")
    repeated = sorted({v for k, v in zip(keys, values) if keys.count(k) > 1})
    if repeated:
        raise ConfigError(f"{flag} names the same {what} more than once ({', '.join(repeated)}); "
                          "name each once")


def build_grid(config_file: str, overrides: list[str], tasks: list[str], agents: list[str],
               seeds: list[int], root: str, threads: int, eval_flags: str,
               allow_config_change: bool = False) -> list[Run]:
    """Every run of the grid with its commands; each run's config is validated first, and
    checked against the run already in its folder unless allow_config_change."""
    for override in overrides:
        if override.startswith(_RESERVED):
            raise ConfigError(f"{override.split('=')[0]} is set by the sweep: use --tasks, "
                              "--agents and --seeds")
    _distinct("--tasks", "task", [published_task(t) for t in tasks], tasks)
    _distinct("--agents", "agent", agents, agents)
    base = load_config(config_file, overrides)
    path, sep, arg = config_file.partition(":")
    config_file = f"{os.path.abspath(path)}{sep}{arg}"  # jobs may start in another directory
    runs, configs = [], []
    resume = ("--allow_config_change",) if allow_config_change else ()
    eval_words = eval_flag_words(eval_flags)
    for task in tasks:
        for agent in agents:
            for seed in seeds:
                config = base.copy_and_resolve_references()
                config.task, config.agent.name, config.seed = task, agent, seed
                validate(config)
                workdir = os.path.abspath(run_folder(root, task, agent, seed))
                configs.append(config)
                train = (sys.executable, "-m", "gac_dmc.train", f"--config={config_file}",
                         f"--config.task={task}", f"--config.agent.name={agent}",
                         f"--config.seed={seed}", f"--config.num_threads={threads}", *overrides,
                         f"--workdir={workdir}", *resume)
                # The job starts the evaluator first; the trainer then creates the run.
                evaluate = (sys.executable, "-m", "gac_dmc.evaluate", f"--workdir={workdir}",
                            "--wait_for_run", *eval_words)
                runs.append(Run(task, agent, seed, workdir, train, evaluate))
    check_eval_flags(eval_flags, eval_words)
    if not allow_config_change:
        refuse_other_configs(runs, configs)
    return runs


def _slurm_executor_class(preview: bool):
    """submitit's SlurmExecutor; for a preview, one that does not insist on finding srun here."""
    import submitit

    if not preview:
        return submitit.SlurmExecutor

    class PreviewSlurmExecutor(submitit.SlurmExecutor):
        @classmethod
        def affinity(cls) -> int:
            return 1

    return PreviewSlurmExecutor


def sbatch_options() -> dict[str, str]:
    """--sbatch=name=value flags as submitit's additional_parameters."""
    options = {}
    for option in _SBATCH.value:
        name, sep, value = option.partition("=")
        if not sep or not name or name.startswith("-"):
            raise ConfigError(f"--sbatch={option!r} must be name=value, e.g. "
                              "--sbatch=reservation=rl")
        if name == "comment":
            raise ConfigError("--sbatch=comment=... is taken: the sweep marks its jobs with "
                              "the Slurm comment to recognise them in the queue")
        options[name] = value
    return options


def check_slurm_time() -> None:
    """Refuses a warning window too short to save in, or a time limit that it would dominate."""
    delay, limit_s = _SIGNAL_DELAY.value, _TIME_MIN.value * 60
    if delay < _MIN_SIGNAL_DELAY_S:
        raise ConfigError(f"--signal_delay_s={delay} leaves too little time to write a "
                          f"checkpoint; use at least {_MIN_SIGNAL_DELAY_S}")
    if limit_s < _TIME_PER_SIGNAL_DELAY * delay:
        raise ConfigError(
            f"--time_min={_TIME_MIN.value:g} is shorter than {_TIME_PER_SIGNAL_DELAY} x "
            f"--signal_delay_s={delay} ({_TIME_PER_SIGNAL_DELAY * delay / 60:g} min): each job "
            "would spend much of its allocation saving and requeueing; raise --time_min")


def make_executor(kind: str, folder: str, preview: bool = False):
    """A submitit executor with this sweep's resources."""
    import submitit

    if kind == "local":
        executor = submitit.LocalExecutor(folder=folder, max_num_timeout=_MAX_REQUEUES.value)
        executor.update_parameters(timeout_min=_TIME_MIN.value,
                                   signal_delay_s=_SIGNAL_DELAY.value)
        return executor
    try:
        executor = _slurm_executor_class(preview)(folder=folder,
                                                  max_num_timeout=_MAX_REQUEUES.value)
    except RuntimeError as e:
        raise ConfigError(f"{e} (--executor=slurm runs on a Slurm login node)") from None
    params = {"time": int(_TIME_MIN.value), "cpus_per_task": _CPUS.value,
              "mem": f"{int(_MEM_GB.value * 1024)}MB", "array_parallelism": _ARRAY_PARALLELISM.value,
              "job_name": "gac_dmc", "signal_delay_s": _SIGNAL_DELAY.value, "setup": list(_SETUP.value)}
    if _GPUS.value:
        params["gpus_per_node"] = _GPUS.value
    for name, flag in (("partition", _PARTITION), ("account", _ACCOUNT), ("qos", _QOS),
                       ("constraint", _CONSTRAINT)):
        if flag.value:
            params[name] = flag.value
    # Requeueable even where the cluster's JobRequeue default says otherwise: preemption and
    # submitit's requeue at the time limit both need it.
    params["additional_parameters"] = {"requeue": True, "comment": job_comment(folder),
                                       **sbatch_options()}
    executor.update_parameters(**params)
    return executor


def slurm_script(executor, num_jobs: int) -> str:
    """The sbatch file submitit writes for an array of `num_jobs` jobs."""
    array = type(executor)(executor.folder, executor.max_num_timeout)
    array.update_parameters(**executor.parameters)
    array.parameters["map_count"] = num_jobs
    return array._make_submission_file_text(array._submitit_command_str, "preview")


def make_job(run: Run) -> TrainAndEvaluate:
    """The submitit job of one run."""
    from gac_dmc.run_job import TrainAndEvaluate

    return TrainAndEvaluate(list(run.train_command), list(run.eval_command), run.workdir,
                            signal_delay_s=_SIGNAL_DELAY.value)


def submit_slurm(executor: submitit.SlurmExecutor, folder: str, runs: list[Run],
                 finished: int) -> None:
    """Submits the runs that have no job in the Slurm queue, and records their job ids."""
    with submission_lock(folder):
        queued = queued_runs(folder, [r.workdir for r in runs])
        todo = [r for r in runs if r.workdir not in queued]
        print(f"{finished + len(runs)} runs: {finished} finished, {len(queued)} queued on "
              f"Slurm, {len(todo)} to submit", flush=True)
        for workdir, (job_id, state) in sorted(queued.items()):
            print(f"  queued: {workdir} (job {job_id}, {state})")
        if not todo:
            return
        with executor.batch():
            jobs = [executor.submit(make_job(r)) for r in todo]
        record_jobs(folder, {r.workdir: j.job_id for r, j in zip(todo, jobs)})
    print(f"submitted {len(jobs)} jobs: {jobs[0].job_id.split('_')[0]}", flush=True)


def failure_reason(log: str, error: Exception) -> str:
    """Why a job failed, in one line: the last one-line error of our programs in its log (the
    trainer writes there), else the exception the job raised, not submitit's pointers to logs."""
    with contextlib.suppress(OSError), open(log, errors="replace") as f:
        ours = [line.strip() for line in f if re.match(r"gac_dmc[\w.]*: error: ", line)]
        if ours:
            return ours[-1]
    raised = [line for line in str(error).splitlines() if re.match(r"\w+(Error|Exception): ", line)]
    return (raised or str(error).strip().splitlines() or [repr(error)])[-1]


def run_local(executor, runs: list[Run], max_parallel: int) -> int:
    """Keeps at most `max_parallel` jobs running until all end; returns the number that failed
    or were stopped. SIGTERM or SIGINT stops the running jobs (their trainers save) and ends the
    sweep with 128 + the signal once they have ended."""
    queue, running, failed = list(runs), {}, 0
    stop: list[int] = []  # the signals received; acted on here, outside the handler

    def record(received: int, frame: object) -> None:
        stop.append(received)

    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, record)
    stopping = False
    while queue or running:
        while queue and len(running) < max_parallel and not stop:
            run = queue.pop(0)
            # A terminal's Ctrl-C reaches every process of the sweep: submitit's controller and
            # the job would print KeyboardInterrupt tracebacks, so they start with SIGINT ignored
            # (an ignored signal stays ignored across exec); the trainer and the evaluator
            # install their own handlers, and the sweep stops the jobs itself.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                job = executor.submit(make_job(run))
            finally:
                signal.signal(signal.SIGINT, record)
            running[job] = run
            print(f"started {run.workdir} (job {job.job_id})", flush=True)
        if stop and not stopping:
            print(f"sweep: {signal.Signals(stop[0]).name}: stopping the {len(running)} running "
                  f"jobs, whose trainers save; {len(queue)} runs not started", file=sys.stderr,
                  flush=True)
            for job in running:  # a local job's id is its process's pid
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(job.job_id), signal.SIGTERM)
            queue, stopping = [], True
        time.sleep(1.0)
        for job in [j for j in running if j.done()]:
            run = running.pop(job)
            if not job.paths.result_pickle.exists():
                # Its trainer was stopped by a signal and saved (or the job was killed); asking
                # for its result would wait for one that never comes.
                failed += not stopping
                print(f"stopped {run.workdir}; it resumes when the sweep runs again (log: "
                      f"{job.paths.stderr})", flush=True)
                continue
            try:
                job.result()
                print(f"finished {run.workdir}", flush=True)
            except Exception as e:  # submitit re-raises the job's error with its traceback
                failed += 1
                print(f"FAILED {run.workdir}: {failure_reason(job.paths.stderr, e)} "
                      f"(log: {job.paths.stderr})", file=sys.stderr, flush=True)
    if stop:
        print(f"sweep: stopped by {signal.Signals(stop[0]).name}; rerun the same command to "
              "resume", file=sys.stderr, flush=True)
        sys.exit(128 + stop[0])
    return failed


def split_config_overrides(argv: list[str]) -> tuple[list[str], list[str]]:
    """Separates --config.<field>=<value> (for the trainers) from this script's own flags."""
    own = [a for a in argv if not a.startswith("--config.")]
    return own, [a for a in argv if a.startswith("--config.")]


_OVERRIDES: list[str] = []


def parse_flags(argv: list[str]) -> list[str]:
    own, _OVERRIDES[:] = split_config_overrides(argv)
    return one_line_flags_parser("sweep")(own)


def main(argv: list[str]) -> None:
    logging.set_verbosity(logging.WARNING)
    if len(argv) > 1:
        sys.exit(f"sweep: error: unexpected arguments {argv[1:]}; use --flag=value")
    try:
        if not _TASKS.value or not _ROOT.value:
            raise ConfigError("--tasks and --root are required")
        if not _MEM_GB.value > 0:
            raise ConfigError(f"--mem_gb must be positive, got {_MEM_GB.value}")
        if not _TIME_MIN.value > 0 or _MAX_REQUEUES.value < 0:
            raise ConfigError(f"--time_min must be positive and --max_requeues >= 0, got "
                              f"{_TIME_MIN.value:g} and {_MAX_REQUEUES.value}")
        sbatch_options()
        if _EXECUTOR.value == "slurm":
            check_slurm_time()
        runs = build_grid(_CONFIG.value, _OVERRIDES, _TASKS.value, _AGENTS.value,
                          parse_seeds(_SEEDS.value), _ROOT.value, _THREADS.value,
                          _EVAL_FLAGS.value, _ALLOW_CHANGE.value)
    except ConfigError as e:
        sys.exit(f"sweep: error: {e}")
    folder = os.path.join(os.path.abspath(_ROOT.value), ".submitit")
    if _DRY_RUN.value:
        for run in runs:
            print(f"{run.task} {run.agent} seed {run.seed}: {run.workdir}")
            print(f"  train:    {shlex.join(run.train_command)}")
            print(f"  evaluate: {shlex.join(run.eval_command)}")
        if _EXECUTOR.value == "slurm":
            print("sbatch script:")
            print(slurm_script(make_executor("slurm", folder, preview=True), len(runs)))
        print(f"{len(runs)} runs")
        return
    try:
        todo = [r for r in runs if run_status(r.workdir).state != "done"]
    except RowsError as e:
        sys.exit(f"sweep: error: {e}")
    if _EXECUTOR.value == "local" or not todo:
        print(f"{len(runs)} runs: {len(runs) - len(todo)} finished, {len(todo)} to run",
              flush=True)
    if not todo:
        return
    try:
        executor = make_executor(_EXECUTOR.value, folder)
        if _EXECUTOR.value == "slurm":
            submit_slurm(executor, folder, todo, len(runs) - len(todo))
            return
    except (ConfigError, QueueError) as e:
        sys.exit(f"sweep: error: {e}")
    failed = run_local(executor, todo, _MAX_PARALLEL.value or os.cpu_count() or 1)
    if failed:
        sys.exit(f"sweep: {failed} of {len(todo)} runs did not finish; rerun the same command to "
                 "resume")


if __name__ == "__main__":
    run_app(main, "sweep", parse_flags)
