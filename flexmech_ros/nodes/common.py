"""What the three nodes share: the Jazzy ``main`` pattern and time stamps."""

import math
import sys
import threading

import rclpy
from builtin_interfaces.msg import Time
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from ..core.errors import FlexmechError


def to_stamp(t):
    """``builtin_interfaces/Time`` of ``t`` seconds."""
    sec = math.floor(t)
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return Time(sec=int(sec), nanosec=nsec)


def from_stamp(stamp):
    """Seconds of a ``builtin_interfaces/Time``."""
    return stamp.sec + stamp.nanosec * 1e-9


def coerce(default, value):
    """``value`` in the type of ``default``: ``-p rate:=100`` (an integer) sets a float parameter."""
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(default, list) and isinstance(value, (list, tuple)):
        return list(value)
    return value


def declare_parameters(node, table):
    """Declare ``{name: (default, description, read_only)}``; returns the values, type-checked.

    Numbers accept integers for float parameters; any other type mismatch is
    an error naming the parameter, the value and the expected type.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for name, (default, desc, read_only) in table.items():
        node.declare_parameter(name, default, ParameterDescriptor(
            description=desc, read_only=read_only, dynamic_typing=isinstance(default, float)))
        value = coerce(default, node.get_parameter(name).value)
        if type(value) is not type(default) and not (isinstance(default, list) and isinstance(value, list)):
            raise FlexmechError(f"parameter {name} must be a {type(default).__name__}, got {value!r}")
        values[name] = value
    return values


class Worker:
    """``target`` in a daemon thread, until :meth:`stop` or until rclpy shuts the context down.

    ``target(stopping)`` loops while ``not stopping.is_set()``. rclpy invalidates
    the context from its SIGINT/SIGTERM handler while the worker may be
    publishing; that publish raises, and the worker ends quietly.
    """

    def __init__(self, node, target, name):
        self.stopping = threading.Event()

        def run():
            try:
                target(self.stopping)
            except Exception:  # noqa: BLE001
                if node.context.ok():
                    raise

        self.thread = threading.Thread(target=run, name=name, daemon=True)
        self.thread.start()

    def stop(self, timeout=2.0):
        self.stopping.set()
        if self.thread.is_alive():
            self.thread.join(timeout=timeout)


def run_node(factory, name, args=None):
    """``rclpy.init``, spin the node made by ``factory()``, clean up; returns the exit code.

    Bad parameters (the node's own validation or rclpy's type checks) end the
    process with one ``<name>: error: ...`` line and exit code 2.
    """
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FlexmechError, ParameterException) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
