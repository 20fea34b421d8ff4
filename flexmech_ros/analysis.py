"""Reading a recorded run back and judging it: step metrics, loop latency, gaps, plots.

No rclpy: bags are read with ``rosbags`` (:func:`flexmech_ros.bags.iter_messages`).
"""

import numpy as np

from .bags import iter_messages
from .topics import COMMANDS as CMD, DIAGNOSTICS as DIAG, GT_ELASTIC as ELASTIC, GT_ERLS as ERLS, JOINT_STATES as JOINTS

CTRL_STATE = "pid_controller_node/controller_state"


def _stamp(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


class RecordedRun:
    """Arrays of a bag (a rosbag2 directory) of the plant (and controller) in namespace ``ns``.

    Attributes
    ----------
    t : (m,) joint-state stamps [s] (simulation time)
    q, shaft, tau : (m,) ERLS crank angle (from ``ground_truth/erls``), shaft angle [rad], applied
        torque [N m]
    t_el : (k,) stamps of the elastic displacements; ``elastic[name]`` (k,) [m]
    ctrl_t, ctrl_setpoint, ctrl_command : controller state (stamp of the measurement used)
    diagnostics : dict of the last plant diagnostics
    controller_diagnostics : dict of the last diagnostics of a controller that publishes them
        (``<node>: controller``, e.g. lqg_controller_node)
    counts : messages per topic
    """

    def __init__(self, path, ns="/"):
        name = {k: ns.rstrip("/") + "/" + k for k in (JOINTS, ERLS, ELASTIC, CTRL_STATE, CMD)}
        plant_status = f"{ns.rstrip('/')}/plant_node: plant"
        self.counts = {}
        js, erls, el, cs, cmd_log = [], {}, [], [], []
        el_names = None
        self.diagnostics = {}
        self.controller_diagnostics = {}
        for topic, t, m in iter_messages(path):         # streamed: no message objects kept
            self.counts[topic] = self.counts.get(topic, 0) + 1
            if topic == name[JOINTS]:
                js.append((_stamp(m), t * 1e-9, m.position[0], m.effort[0]))
            elif topic == name[ERLS]:
                erls[_stamp(m)] = m.position[0]
            elif topic == name[ELASTIC]:
                el_names = el_names or list(m.name)
                el.append((_stamp(m), np.asarray(m.position, dtype=float)))
            elif topic == name[CTRL_STATE]:
                cs.append((_stamp(m), m.position[0], m.effort[0]))
            elif topic == name[CMD]:
                cmd_log.append(t * 1e-9)
            elif topic == DIAG:
                for st in m.status:
                    if st.name == plant_status:
                        self.diagnostics = {kv.key: kv.value for kv in st.values}
                    elif st.name.endswith(": controller"):
                        self.controller_diagnostics = {kv.key: kv.value for kv in st.values}
        if not js:
            raise ValueError(f"{path}: no {name[JOINTS]} messages recorded")
        # The recorder may hear joint_states a moment before ground_truth/erls (topics match one
        # by one at start-up), and stop between the two publications of a step at the end: the
        # run spans the joint states from the first to the last that has its q.
        first, last = 0, len(js)
        if erls:
            has_q = [i for i, j in enumerate(js) if j[0] in erls]
            if has_q:
                first, last = has_q[0], has_q[-1] + 1
        self.t, self.t_log, self.shaft, self.tau = (np.array(c) for c in zip(*js[first:last]))
        self.cmd_log_t = np.array(cmd_log)
        # q at the joint-state stamps (same stamps: one publication of both per step)
        self.q = np.array([erls.get(t, np.nan) for t in self.t])
        self.t_el = np.array([t for t, _ in el])
        self.elastic = {}
        if el:
            pos = np.stack([p for _, p in el])
            self.elastic = {key: pos[:, k] for k, key in enumerate(el_names)}
        self.ctrl_t, self.ctrl_setpoint, self.ctrl_command = (
            (np.array(c) for c in zip(*cs)) if cs else (np.zeros(0), np.zeros(0), np.zeros(0)))

    def while_controlled(self):
        """Mask of the joint states recorded while the controller was still commanding.

        The controller stops before the plant at the end of a run; what the plant
        does afterwards (watchdog, zero torque) is not part of the closed loop.
        """
        if not len(self.cmd_log_t):
            return np.ones(len(self.t), dtype=bool)
        return self.t_log <= self.cmd_log_t.max()


def residual_vibration(run, *, step, nodes, reach=0.98):
    """RMS [m] of each node's elastic displacement ``hypot(s_x, s_y)`` after the shaft angle first
    reached ``reach`` of a set-point ``step`` [rad] (from its first value), and that time [s]
    after the step began (NaN and NaN when it never did).

    ``nodes``: 1-based node numbers of the plant's mesh (e.g. its midspans).
    """
    live = run.while_controlled()
    t, y = run.t[live], run.shaft[live]
    rel = (y - y[0]) / step
    moving = np.flatnonzero(run.tau[live] != 0.0)
    t_step = t[moving[0]] if len(moving) else t[0]
    hit = np.flatnonzero((rel >= reach) & (t >= t_step))
    if not len(hit):
        return {n: float("nan") for n in nodes}, float("nan")
    t98 = t[hit[0]]
    sel = (run.t_el >= t98) & (run.t_el <= t[-1])
    out = {}
    for n in nodes:
        d = np.hypot(run.elastic[f"node{n}_s_x"][sel], run.elastic[f"node{n}_s_y"][sel])
        out[n] = float(np.sqrt(np.mean(d * d))) if d.size else float("nan")
    return out, float(t98 - t_step)


def missing_stamps(stamps, dt=None):
    """Messages missing from a sequence published every ``dt`` [s] (between first and last).

    ``dt`` defaults to the median spacing of the stamps.
    """
    if len(stamps) < 2:
        return 0
    if dt is None:
        dt = float(np.median(np.diff(np.sort(stamps))))
    idx = np.round((np.asarray(stamps) - stamps[0]) / dt).astype(int)
    return int(idx[-1] + 1 - np.unique(idx).size)


def loop_latency(run, dt, with_stamps=False):
    """Plant -> controller -> plant latency [s] of every command, from stamps.

    The controller stamps its state with the measurement a command was
    computed from; the plant's joint states report the torque applied over
    the step ending at their stamp. The latency of a command is the start of
    the first step applying exactly that torque minus the measurement stamp
    (the plant applies a command at the first step boundary after it
    arrives, so the floor is one physics step). ``with_stamps``: also the measurement stamps
    of the commands found, as ``(stamps, latencies)``.
    """
    if not len(run.ctrl_t):
        return (np.zeros(0), np.zeros(0)) if with_stamps else np.zeros(0)
    order = np.argsort(run.t)
    t, tau = run.t[order], run.tau[order]
    out, stamps = [], []
    for s_k, c in zip(run.ctrl_t, run.ctrl_command):
        j = np.searchsorted(t, s_k + 1e-9, side="left")
        hit = np.flatnonzero(tau[j:j + 200] == c)
        if hit.size:
            out.append(t[j + hit[0]] - dt - s_k)
            stamps.append(s_k)
    return (np.asarray(stamps), np.asarray(out)) if with_stamps else np.asarray(out)


def plot_run(run, path, title="flexmech_ros run"):
    """Crank angle, torque and midspan displacements of a recorded run to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = run.t[0]
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].plot(run.t - t0, run.q, label="q (ERLS crank angle)")
    ax[0].plot(run.t - t0, run.shaft, "--", label="crank shaft angle q + theta_1")
    if len(run.ctrl_t):
        ax[0].step(run.ctrl_t - t0, run.ctrl_setpoint, ":", where="post", label="set-point")
    ax[0].set_ylabel("angle [rad]")
    ax[0].legend(loc="best", fontsize=8)
    ax[1].plot(run.t - t0, run.tau, label="applied torque")
    ax[1].set_ylabel("torque [N m]")
    ax[1].legend(loc="best", fontsize=8)
    for node, label in (("node4", "midspan BC (node 4)"), ("node7", "midspan CD (node 7)")):
        for c in ("s_x", "s_y"):
            key = f"{node}_{c}"
            if key in run.elastic:
                ax[2].plot(run.t_el - t0, run.elastic[key] * 1e3, label=f"{label} {c}")
    ax[2].set_ylabel("elastic displacement [mm]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="best", fontsize=8, ncol=2)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
