"""A real single-node Slurm cluster on this machine for the tests: its own munged, slurmctld and
slurmd, configured in a private folder on free ports, stopped with everything it ran."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import time
from typing import Callable, Iterator

DAEMONS = ("munged", "mungekey", "slurmctld", "slurmd")
CLIENTS = ("sbatch", "squeue", "scontrol", "scancel", "srun", "sinfo")
START_GUARD_S = 120  # a hang guard for the daemons' start, not a deadline


class Unavailable(RuntimeError):
    """This machine cannot run the cluster; the message says why."""


def _program(name: str) -> str:
    path = shutil.which(name) or shutil.which(name, path="/usr/sbin:/sbin")
    if path is None:
        raise Unavailable(f"{name} is not installed (apt-get install slurm-wlm munge)")
    return path


def _free_ports(n: int) -> list[int]:
    sockets = [socket.socket() for _ in range(n)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def _memory_mb() -> int:
    with open("/proc/meminfo") as f:
        return int(f.readline().split()[1]) // 1024


def _conf(folder: str, host: str, munge_socket: str) -> str:
    ctld_port, slurmd_port = _free_ports(2)
    return "\n".join([
        "ClusterName=gacdmctest", f"SlurmctldHost={host}", "SlurmUser=root", "SlurmdUser=root",
        "AuthType=auth/munge", "CredType=cred/munge", f"AuthInfo=socket={munge_socket}",
        f"StateSaveLocation={folder}/state", f"SlurmdSpoolDir={folder}/spool",
        f"SlurmctldPidFile={folder}/slurmctld.pid", f"SlurmdPidFile={folder}/slurmd.pid",
        f"SlurmctldLogFile={folder}/slurmctld.log", f"SlurmdLogFile={folder}/slurmd.log",
        f"SlurmctldPort={ctld_port}", f"SlurmdPort={slurmd_port}",
        "ProctrackType=proctrack/linuxproc", "TaskPlugin=task/none",
        "JobAcctGatherType=jobacct_gather/none", "AccountingStorageType=accounting_storage/none",
        "SelectType=select/cons_tres", "SelectTypeParameters=CR_CPU", "MpiDefault=none",
        "ReturnToService=2", "SchedulerType=sched/backfill", "MinJobAge=300",
        # SIGTERM to SIGKILL on a requeue: long enough for a trainer's save on a busy machine.
        "KillWait=120",
        f"NodeName={host} CPUs={os.cpu_count()} RealMemory={_memory_mb() // 2} State=UNKNOWN",
        f"PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP", ""])


def _last_lines(logs: list[str]) -> str:
    lines = []
    for path in logs:
        if os.path.exists(path):
            with open(path) as f:
                lines += f.read().strip().splitlines()[-1:]
    return "; ".join(lines) or "no log"


def _wait_for(check: Callable[[], bool], what: str, logs: list[str]) -> None:
    deadline = time.monotonic() + START_GUARD_S
    while not check():
        if time.monotonic() > deadline:
            raise Unavailable(f"{what} did not come up ({_last_lines(logs)})")
        time.sleep(0.2)


def _end_jobs(programs: dict[str, str], env: dict[str, str]) -> None:
    """Cancels every job and kills what is left of them while slurmd still knows their pids."""
    def client(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(args, env=env, capture_output=True, text=True,
                              timeout=START_GUARD_S)

    def no_jobs() -> bool:
        queue = client(programs["squeue"], "--noheader")
        return queue.returncode != 0 or not queue.stdout.strip()

    with contextlib.suppress(subprocess.TimeoutExpired, Unavailable):
        client(programs["scancel"], "--full", f"--user={os.getuid()}")
        _wait_for(no_jobs, "the end of every job", [])
    with contextlib.suppress(subprocess.TimeoutExpired):
        pids = client(programs["scontrol"], "listpids").stdout.split("\n")[1:]
        for pid in {line.split()[0] for line in pids if line.split()}:
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), signal.SIGKILL)


@contextlib.contextmanager
def local_cluster(folder: str) -> Iterator[dict[str, str]]:
    """Starts the cluster in `folder` and yields the environment that points clients at it."""
    if os.geteuid() != 0:
        raise Unavailable("slurmd runs jobs as their user only when started as root")
    programs = {name: _program(name) for name in (*DAEMONS, *CLIENTS)}
    for sub in ("state", "spool"):
        os.makedirs(os.path.join(folder, sub), exist_ok=True)
    host = socket.gethostname().split(".")[0]
    munge_socket = os.path.join(folder, "munge.sock")
    conf = os.path.join(folder, "slurm.conf")
    with open(conf, "w") as f:
        f.write(_conf(folder, host, munge_socket))
    env = {**os.environ, "SLURM_CONF": conf}
    key = os.path.join(folder, "munge.key")
    subprocess.run([programs["mungekey"], "--create", f"--keyfile={key}"], check=True,
                   capture_output=True)
    daemons = []
    try:
        daemons.append(subprocess.Popen(
            [programs["munged"], "--foreground", "--force", f"--socket={munge_socket}",
             f"--key-file={key}", f"--pid-file={folder}/munged.pid",
             f"--seed-file={folder}/munged.seed", f"--log-file={folder}/munged.log"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait_for(lambda: os.path.exists(munge_socket), "munged", [f"{folder}/munged.log"])
        for name in ("slurmctld", "slurmd"):
            daemons.append(subprocess.Popen([programs[name], "-D", "-f", conf], env=env,
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        logs = [f"{folder}/slurmctld.log", f"{folder}/slurmd.log"]

        def idle() -> bool:
            for daemon in daemons:
                if daemon.poll() is not None:
                    raise Unavailable(f"{daemon.args[0]} exited with {daemon.returncode} "
                                      f"({_last_lines(logs)})")
            out = subprocess.run([programs["sinfo"], "--noheader", "--format=%T"], env=env,
                                 capture_output=True, text=True, timeout=START_GUARD_S)
            return out.returncode == 0 and out.stdout.strip() == "idle"

        _wait_for(idle, "the Slurm node", logs)
        yield env
    finally:
        if len(daemons) == 3:
            _end_jobs(programs, env)
        for daemon in reversed(daemons):
            daemon.terminate()
        for daemon in reversed(daemons):
            try:
                daemon.wait(timeout=60)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
