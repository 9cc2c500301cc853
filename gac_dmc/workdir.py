"""The layout of a run's folder (see WORKSPACE.md), its lock, atomic JSON files, and opening
files in it without following symbolic links."""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import json
import os
from typing import IO, Any, Callable


@dataclasses.dataclass(frozen=True)
class RunPaths:
    """Where each writer puts what; the trainer owns all but `eval_dir`."""

    root: str

    def _join(self, *parts: str) -> str:
        return os.path.join(self.root, *parts)

    @property
    def config(self) -> str:
        return self._join("config.json")

    @property
    def config_changes(self) -> str:
        return self._join("config_changes.jsonl")

    @property
    def checkpoints(self) -> str:
        return self._join("checkpoints")

    @property
    def policy(self) -> str:
        return self._join("policy")

    @property
    def forked_from(self) -> str:
        return self._join("forked_from.json")

    @property
    def train_metrics(self) -> str:
        return self._join("metrics", "train.jsonl")

    @property
    def first_reward(self) -> str:
        return self._join("metrics", "first_reward.json")

    @property
    def train_tensorboard(self) -> str:
        return self._join("tensorboard", "train")

    @property
    def done(self) -> str:
        return self._join("DONE")

    @property
    def failed(self) -> str:
        return self._join("FAILED")

    @property
    def lock(self) -> str:
        return self._join("trainer.lock")

    @property
    def eval_dir(self) -> str:
        return self._join("eval")

    @property
    def eval_scores(self) -> str:
        return self._join("eval", "scores.jsonl")

    @property
    def eval_best(self) -> str:
        return self._join("eval", "best.json")

    @property
    def eval_videos(self) -> str:
        return self._join("eval", "videos")

    @property
    def eval_tensorboard(self) -> str:
        return self._join("eval", "tensorboard")

    @property
    def eval_lock(self) -> str:
        return self._join("eval", "evaluator.lock")

    @property
    def eval_log(self) -> str:
        return self._join("eval", "evaluator.log")  # a sweep job's evaluator output

    def plot(self, name: str) -> str:
        """A figure or report of the reading tools (plot, critic_bias, visualize_q, ...)."""
        return self._join("plots", name)


def run_folder(root: str, task: str, agent: str, seed: int) -> str:
    """Where trainers, sweeps and the benchmarks put the run of (task, agent, seed) under root."""
    return os.path.join(root, task, agent, f"seed{seed}")


# gac_dmc.fork assembles a run folder at `<folder>` + this before renaming it into place; readers
# that look for runs skip such a folder, which a killed fork may leave behind.
FORK_TMP_SUFFIX = ".fork-tmp"


class LinkInRunFolder(RuntimeError):
    """A file of a run folder is a symbolic link; writing it would change what it points to."""


def _open_no_follow(path: str, flags: int, mode: str) -> IO:
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise LinkInRunFolder(
                f"{path} is a symbolic link; gac_dmc never writes through a link in a run folder: "
                "remove the link (put the real file there if it was one), then rerun") from None
        raise
    return os.fdopen(fd, mode)


def open_append(path: str) -> IO:
    """Appends to the file at `path`, created if missing; a symbolic link there is refused."""
    return _open_no_follow(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, "a")


def open_new(path: str, binary: bool = False) -> IO:
    """A new empty file at `path` (a temporary name of ours): whatever stood there, a leftover or
    a link, is unlinked first, so nothing outside the folder is written or removed."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    return _open_no_follow(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, "wb" if binary else "w")


def write_json_atomic(path: str, obj: Any) -> None:
    """Readers see the old file or the new one, never a part."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open_new(tmp) as f:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _replace_whole(path: str, write: Callable[[IO], Any], binary: bool = False) -> None:
    """`write` into a temporary file renamed over `path`, so readers see the old file or the new
    one; its folder is made if missing."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"  # a fixed name: the next write replaces what a killed one left
    with open_new(tmp, binary=binary) as f:
        write(f)
    os.replace(tmp, path)


def write_text_atomic(path: str, text: str) -> None:
    """A report file that readers see whole or not at all."""
    _replace_whole(path, lambda f: f.write(text))


def save_figure_atomic(fig: Any, path: str) -> None:
    """A matplotlib figure as a PNG that readers see whole or not at all."""
    _replace_whole(path, lambda f: fig.savefig(f, format="png", dpi=100), binary=True)


def read_json(path: str) -> Any:
    with open(path) as f:
        return json.load(f)


class LockHeld(RuntimeError):
    """Another live process holds the workdir, or a folder stands where its lock file goes."""


def acquire_lock(path: str, holder: str = "trainer") -> IO:
    """An exclusive flock; the kernel drops it when its holder dies, so a crash never leaves it."""
    try:
        handle = _open_no_follow(path, os.O_RDWR | os.O_CREAT, "r+")
    except IsADirectoryError:
        raise LockHeld(f"{path} is a folder where the {holder}'s lock file goes; remove it, "
                       "then rerun") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        pid = handle.read().strip() or "unknown"
        handle.close()
        raise LockHeld(f"another {holder} (pid {pid}) is running in {os.path.dirname(path)}; "
                       "stop it or choose another --workdir") from None
    handle.seek(0)
    handle.truncate()
    handle.write(str(os.getpid()))
    handle.flush()
    return handle


def config_changes(config: Any, saved: dict | None) -> dict[str, list]:
    """How config differs from a run's saved config.json ({} for a new run), once the fields it
    leaves to the run (agent.bf16 and agent.warmup_actions None) are resolved in place: as the run
    used them so far, else the hardware's precision and the agent's paper's warm-up."""
    from gac_dmc.agents import agent_class
    from gac_dmc.config import config_differences, config_to_dict, upgrade_saved
    from gac_dmc.device import native_bf16, resolve_device

    used = upgrade_saved(saved)["agent"] if saved else {}
    if config.agent.bf16 is None:  # the device only for a new run: a sweep's host may lack it
        config.agent.bf16 = (bool(used["bf16"]) if "bf16" in used
                             else native_bf16(resolve_device(config.device)))
    if config.agent.warmup_actions is None:  # the class (and torch) only for a new run
        config.agent.warmup_actions = (used["warmup_actions"] if "warmup_actions" in used
                                       else agent_class(config.agent.name).PAPER_WARMUP_ACTIONS)
    return config_differences(saved, config_to_dict(config)) if saved is not None else {}


def describe_changes(changed: dict[str, list]) -> str:
    """'field: saved -> current; ...' for a one-line error."""
    return "; ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changed.items())


def prepare_workdir(config: Any, workdir: str, allow_config_change: bool
                    ) -> tuple[RunPaths, IO, dict[str, list]]:
    """Creates the run folder (never inside another run's: config.json and trainer.lock), takes
    its lock and checks the config against config.json; returns the allowed changes, which
    `record_config_change` writes once the run has resumed under them."""
    from gac_dmc.config import ConfigError, config_to_dict, read_saved

    paths = RunPaths(os.path.abspath(workdir))
    above = run_folder_above(paths.root)
    if above:
        raise ConfigError(f"workdir {workdir} is inside the run folder {above}, where no tool "
                          "would find it; choose a folder outside it")
    below = None if os.path.exists(paths.config) else _run_folder_below(paths.root)
    if below:
        raise ConfigError(f"workdir {workdir} holds the run folder {below}: a run there would hide "
                          "it from the sweep, status and plots; choose a folder of its own")
    try:
        os.makedirs(paths.root, exist_ok=True)
        lock = acquire_lock(paths.lock)
    except OSError as e:
        raise ConfigError(f"cannot write to workdir {workdir}: {e.strerror}") from None
    try:
        changed = config_changes(config,
                                 read_saved(paths.config) if os.path.exists(paths.config) else None)
        if changed and not allow_config_change:
            raise ConfigError(f"config differs from {paths.config} ({describe_changes(changed)}); "
                              "rerun with the original config, or pass --allow_config_change to "
                              "resume anyway")
        if not changed:
            write_json_atomic(paths.config, config_to_dict(config))
    except BaseException:
        lock.close()  # a refused start leaves the folder to the next one at once
        raise
    return paths, lock, changed


def _is_run_folder(folder: str) -> bool:
    paths = RunPaths(folder)
    return os.path.isfile(paths.config) and os.path.isfile(paths.lock)


def run_folder_above(folder: str) -> str | None:
    """The run folder that `folder` lies inside, at any depth, or None."""
    parent = os.path.dirname(os.path.abspath(folder))
    while parent != os.path.dirname(parent):
        if _is_run_folder(parent):
            return parent
        parent = os.path.dirname(parent)
    return None


def _run_folder_below(folder: str, depth: int = 3) -> str | None:
    """A run folder up to `depth` levels below `folder` (a sweep's <task>/<agent>/seed<s>)."""
    try:
        entries = [e.path for e in os.scandir(folder) if e.is_dir(follow_symlinks=False)]
    except OSError:
        return None
    for entry in sorted(entries):
        if _is_run_folder(entry):
            return entry
        found = _run_folder_below(entry, depth - 1) if depth > 1 else None
        if found:
            return found
    return None


def record_config_change(paths: RunPaths, config: Any, changed: dict[str, list]) -> None:
    """config.json and a config_changes.jsonl line for a change the run has resumed under: a
    resume that failed (a checkpoint of other networks) leaves the run's record as it was."""
    import datetime

    from gac_dmc.config import config_to_dict

    with open_append(paths.config_changes) as f:
        f.write(json.dumps({"at": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                            "changed": changed}) + "\n")
    write_json_atomic(paths.config, config_to_dict(config))
