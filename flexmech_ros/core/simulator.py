"""A simulator: advances a system (or an atlas of charts) with a fixed-step integrator.

Like Drake's ``Simulator.AdvanceTo``: the system, its integrator and its state
stay apart; :meth:`Simulator.advance_to` steps to a time, splits steps at the
input's breakpoints so that a switching input switches at its exact time,
and (for an :class:`~flexmech_ros.core.atlas.Atlas`) changes chart when the
configuration nears the end of the current one. The CLI, the experiments and
the real-time plant all step through it.
"""

import numpy as np

from .errors import ConfigurationError, IntegrationError
from .integration import ExponentialIntegrator


class Simulator:
    """State ``(t, chart, x)`` of a system and the stepping of it.

    Parameters
    ----------
    system : System or Atlas
    x0 : array_like, shape (n_state,)
        Initial state (in chart ``chart`` for an atlas).
    dt : float
        Fixed step [s].
    chart : int
        Initial chart of an atlas.
    integrator : ExponentialIntegrator, optional
        For a single system, an integrator to reuse (its tables).
    stops : EndStops, optional
        The mechanism's end stops (:mod:`flexmech_ros.core.stops`): each step solves their
        torques implicitly and appends them to the motors' inputs.
    """

    def __init__(self, system, x0, dt, chart=0, integrator=None, stops=None):
        from .atlas import Atlas

        self.atlas = system if isinstance(system, Atlas) else None
        if self.atlas is not None:
            self.systems, self.integrators = self.atlas.systems, self.atlas.integrators
        else:
            self.systems = [system]
            self.integrators = [integrator or ExponentialIntegrator(system, dt)]
        self.dt = float(self.integrators[0].dt)
        self.chart = int(chart)
        self.x = np.array(x0, dtype=float)
        self.t = 0.0
        self.steps = 0
        self.stops = stops

    @property
    def system(self):
        """The system of the current chart."""
        return self.systems[self.chart]

    @property
    def integrator(self):
        return self.integrators[self.chart]

    def step(self, v, h=None):
        """One step of ``h`` (default ``dt``) with the input ``v`` held; may change chart after it."""
        if self.stops is not None:
            self.x, _ = self.stops.step(self.integrator, self.system, self.x, v, h)
        else:
            self.x = self.integrator.step(self.x, v, h)
        if self.atlas is not None:
            self.chart, self.x = self.atlas.select(self.chart, self.x)
        self.t += self.dt if h is None else h

    def set_state(self, x, chart=0, t=None):
        self.x = np.array(x, dtype=float)
        self.chart = int(chart)
        if t is not None:
            self.t = float(t)

    def advance_to(self, t_end, schedule, on_sample=None, out_dt=None, progress=None):
        """Step to ``t_end`` [s] with ``schedule(t) -> (v, next_breakpoint)``.

        ``on_sample(sim, v)`` is called at the start and every ``out_dt`` (a
        multiple of ``dt``; default every step).
        """
        dt = self.dt
        ratio = (out_dt or dt) / dt
        every = int(round(ratio))
        if every < 1 or abs(ratio - every) > 1e-9:
            raise ConfigurationError(f"dt = {dt:g} s must divide the output period {out_dt:g} s")
        n_steps = int(round((t_end - self.t) / dt))
        eps = 1e-9 * dt
        t0 = self.t
        if on_sample is not None and self.steps == 0:
            on_sample(self, schedule(self.t)[0])
        for k in range(n_steps):
            t1 = t0 + (k + 1) * dt
            while self.t < t1 - eps:
                v, nxt = schedule(self.t + eps)
                h = t1 - self.t
                if nxt < t1 - eps:
                    h = nxt - self.t
                try:
                    self.step(v, None if abs(h - dt) <= eps else h)
                except IntegrationError as exc:
                    raise IntegrationError(f"at t = {self.t:.4f} s: {exc}") from None
            self.t = t1
            self.steps += 1
            if on_sample is not None and self.steps % every == 0:
                on_sample(self, schedule(t1)[0])
            if progress is not None:
                progress(t1, t_end)
        return self.x
