"""Start the nodes as separate processes with DDS on loopback, and stop them cleanly.

What ``ros2 launch`` would do, for the demo, the benchmark and the tests
(launch is not on PyPI). Every child gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST`` and the loopback Fast DDS profile unless the caller set its own,
its own process group, and is stopped with SIGINT (then SIGKILL).
"""

import os
import signal
import subprocess
import sys
import time

from .core.mechanism import config_dir


def ros_env(domain_id=None, base=None):
    """Environment for ROS processes: loopback-only DDS, optional ROS_DOMAIN_ID."""
    env = dict(os.environ if base is None else base)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", os.path.join(config_dir(), "fastdds-loopback.xml"))
    env.pop("ROS_LOCALHOST_ONLY", None)          # deprecated; it disables the range variable
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _param(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_param(v) for v in value) + "]"
    return str(value)


class NodeProcess:
    """One node (``flexmech_ros.nodes.<name>``) in its own process group.

    Parameters
    ----------
    name : str
        ``plant_node``, ``pid_controller_node`` or ``recorder_node``.
    params : dict, optional
        ``-p name:=value`` overrides.
    env : dict
        Environment (see :func:`ros_env`).
    log : str, optional
        File receiving stdout and stderr.
    params_file : str, optional
        ``--params-file``.
    ns : str, optional
        Namespace (``-r __ns:=ns``).
    """

    def __init__(self, name, params=None, env=None, log=None, params_file=None, ns=None):
        cmd = [sys.executable, "-m", f"flexmech_ros.nodes.{name}", "--ros-args"]
        if ns:
            cmd += ["-r", f"__ns:=/{ns.lstrip('/')}"]
        if params_file:
            cmd += ["--params-file", params_file]
        for key, value in (params or {}).items():
            cmd += ["-p", f"{key}:={_param(value)}"]
        self.name = name
        self.log_path = log
        self._log = open(log, "w") if log else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, env=env or ros_env(), stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def alive(self):
        return self.proc.poll() is None

    def signal(self, sig):
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout=10.0):
        """SIGINT, wait up to ``timeout`` [s], then SIGKILL; returns the exit code."""
        self.signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait()
        if self._log is not subprocess.DEVNULL:
            self._log.close()
        return self.proc.returncode

    def output(self):
        if not self.log_path:
            return ""
        with open(self.log_path, encoding="utf-8", errors="replace") as fh:
            return fh.read()


class NodeGroup:
    """Context manager: every process started through it is stopped on exit, in reverse order."""

    def __init__(self, env, log_dir=None):
        self.env = env
        self.log_dir = log_dir
        self.procs = []

    def start(self, name, params=None, params_file=None, ns=None):
        tag = f"{ns.strip('/').replace('/', '_')}_{name}" if ns else name
        log = os.path.join(self.log_dir, f"{tag}.log") if self.log_dir else None
        p = NodeProcess(name, params, self.env, log, params_file, ns)
        self.procs.append(p)
        return p

    def stop_all(self, timeout=10.0):
        for p in reversed(self.procs):
            if p.proc.returncode is None:
                p.stop(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()
        return False


def wait_for(predicate, timeout, interval=0.05):
    """Poll ``predicate()`` until true or ``timeout`` [s]; returns its last value."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > end:
            return value
        time.sleep(interval)
