"""Shared plumbing of the mfdi nodes: validated parameters, message conversion, ``main()``.

* :class:`Params` declares parameters with a ``ParameterDescriptor`` (description, ranges,
  read-only) and a validator; invalid values are refused at set time (and at start-up, from a
  YAML file) with ``SetParametersResult(successful=False, reason=...)``.
* :func:`chunk_to_msg` turns a :class:`mfdi_core.bags.stream.Chunk` into an
  ``mfdi_msgs/StatorCurrents`` message (the way back, for rclpy and bag messages alike, is
  :func:`mfdi_core.bags.stream.chunk_from_message`).
* :class:`ManagedNode` is the managed-node (``rclpy.lifecycle``) base of every mfdi node: the
  standard ``lifecycle_msgs`` services (``~/change_state``, ``~/get_state``, …) and
  ``~/transition_event``, and the four hooks a node fills in (see its docstring).
* :func:`run_node` is the ``main()`` of every node: exit code 0 on SIGINT and SIGTERM, 1 with a
  one-line reason when the process cannot start. A managed node starts ``unconfigured`` (the
  launcher, or any lifecycle supervisor, configures and activates it), or ``active`` with the
  parameter ``autostart: true`` (a node run by hand). Its ``shutdown`` transition ends the
  process (exit code 0), as SIGINT does.

The stop order: rclpy's signal handler shuts the context down on SIGINT/SIGTERM from its own
thread, while the executor may be building its next wait set on the main thread. That wait set
then fails (``RCLError: failed to initialize wait set: the given context is not valid``), and a
timer or publisher may fail likewise. Such errors are part of the stop, not a failure:
:func:`stop_requested` tells them apart, and :func:`run_node` exits 0 without a ``[FATAL]``
line. Then the executor is shut down, the node closed and destroyed, and the context last.

The first SIGINT or SIGTERM only stops the node that way: rclpy's handler shuts the context
down and the executor leaves its loop between two callbacks (a long callback asks
:func:`stop_requested`, as the model server does between runs). Python's own SIGINT handler,
to which rclpy's chains, would also raise ``KeyboardInterrupt`` wherever the main thread
happens to be: inside a model's numba kernel (a spurious "model evaluation failed"), or inside
rclpy's executor, the likely reason why an HF server once ignored SIGINT and SIGTERM until it
was killed (CI, ``test_graph``). :func:`run_node` therefore installs :class:`StopSignals`: the first
signal is counted and left to rclpy, a second one (the launcher's SIGTERM after its SIGINT, or
a second Ctrl-C) raises ``KeyboardInterrupt`` to cut a clean-up that hangs short. rclpy's
shutdown does not always wake an idle executor (under load, about 1 stop in 10–20 left it
waiting on its wait set); a no-op timer every ``STOP_POLL_S`` on each node bounds that wait,
so the executor's loop sees the shut-down context within 0.25 s.
"""
from __future__ import annotations

import array
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from mfdi_core.bags.stream import Chunk

Validator = Callable[[Any], None]


class Params:
    """Declare and validate a node's parameters; ``params.value(name)`` reads one.

    With ``defer_errors`` (managed nodes), an invalid value given at start-up (a params file,
    ``-p``) does not stop the process: the parameter is declared with its default, the reason
    is kept in :attr:`errors` (``configure`` then fails with it), and a later valid ``set``
    clears it.
    """

    def __init__(self, node: Node, defer_errors: bool = False) -> None:
        self.node = node
        self.defer_errors = defer_errors
        #: reasons of the start-up values refused so far, by parameter name (``defer_errors``)
        self.errors: dict[str, str] = {}
        self._validators: dict[str, Validator] = {}
        self._on_change: dict[str, Callable[[Any], None]] = {}
        self._declaring: str | None = None
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._changed)

    def declare(self, name: str, default: Any, description: str, *, read_only: bool = False,
                float_range: tuple[float, float] | None = None,
                int_range: tuple[int, int] | None = None,
                choices: Sequence[str] | None = None, validate: Validator | None = None,
                on_change: Callable[[Any], None] | None = None) -> Any:
        """Declare ``name`` and return its (validated) value."""
        desc = ParameterDescriptor(description=description, read_only=read_only)
        checks: list[Validator] = []
        if float_range is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(float_range[0]), to_value=float(float_range[1]))]
            desc.additional_constraints = f"{float_range[0]} <= value <= {float_range[1]}"
        if int_range is not None:
            desc.integer_range = [IntegerRange(from_value=int(int_range[0]),
                                               to_value=int(int_range[1]), step=1)]
            desc.additional_constraints = f"{int_range[0]} <= value <= {int_range[1]}"
        if choices is not None:
            allowed = tuple(choices)
            desc.additional_constraints = "one of: " + ", ".join(allowed)

            def _choice(v: Any, allowed: tuple[str, ...] = allowed) -> None:
                if v not in allowed:
                    raise ValueError(f"'{v}' is not one of {', '.join(allowed)}")
            checks.append(_choice)
        if validate is not None:
            checks.append(validate)

        def _all(v: Any) -> None:
            for check in checks:
                check(v)
        self._validators[name] = _all
        if on_change is not None:
            self._on_change[name] = on_change
        self._declaring = name  # on_change fires for later changes only
        try:
            return self.node.declare_parameter(name, default, desc).value
        except InvalidParameterValueException as exc:
            if not self.defer_errors:
                raise
            self.errors[name] = str(exc)
            return self.node.declare_parameter(name, default, desc, ignore_override=True).value
        finally:
            self._declaring = None

    def value(self, name: str) -> Any:
        return self.node.get_parameter(name).value

    def _validate(self, params: list) -> SetParametersResult:
        for p in params:
            check = self._validators.get(p.name)
            if check is None:
                continue
            try:
                check(p.value)
            except (ValueError, TypeError) as exc:
                reason = f"invalid value for parameter '{p.name}': {exc}"
                self.node.get_logger().warning(f"rejected: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _changed(self, params: list) -> None:
        for p in params:
            self.errors.pop(p.name, None)
            cb = self._on_change.get(p.name)
            if cb is not None and p.name != self._declaring:
                cb(p.value)


_NP_TYPES = {"f": np.float32, "d": np.float64, "I": np.uint32, "q": np.int64}


def as_array(typecode: str, values: Any) -> array.array:
    """``values`` as an ``array.array`` (what rclpy stores in numeric array fields; it passes
    ``ROS_PYTHON_CHECK_FIELDS`` where a numpy array does not): ``f`` float32, ``d`` float64,
    ``I`` uint32, ``q`` int64."""
    out = array.array(typecode)
    out.frombytes(np.ascontiguousarray(values, dtype=_NP_TYPES[typecode]).tobytes())
    return out


def chunk_to_msg(chunk: Chunk, msg_type: type | None = None) -> Any:
    """A :class:`Chunk` as an ``mfdi_msgs/StatorCurrents`` message."""
    if msg_type is None:
        from mfdi_msgs.msg import StatorCurrents as msg_type  # noqa: N813
    msg = msg_type()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(chunk.stamp_ns), 10**9)
    msg.manoeuvre_id = int(chunk.manoeuvre_id)
    msg.first_sample = int(chunk.first_sample)
    msg.sample_rate_hz = float(chunk.sample_rate_hz)
    msg.manoeuvre = str(chunk.manoeuvre)
    msg.total_samples = int(chunk.total_samples)
    for name, arr in chunk.arrays().items():
        setattr(msg, name, as_array("f", arr))
    return msg


def stop_requested(context: Any = None) -> bool:
    """True once the context is shut down (SIGINT/SIGTERM, or ``rclpy.shutdown``).

    An exception raised by the executor, a timer or a publisher at that point comes from the
    stop itself (the context went away under it), not from a fault of the node.
    """
    return not rclpy.ok(context=context)


def _cleanup(executor: Any, node: Node | None) -> str:
    """Executor first, then the node (``close()`` if it has one, destroy), then the context.

    Returns the first error text, ``""`` when everything went (errors after a stop request
    are part of the stop and are not returned).
    """
    error = ""
    steps: list[Callable[[], Any]] = []
    if executor is not None:
        steps.append(lambda: executor.shutdown(timeout_sec=1.0))
    if node is not None:
        close = getattr(node, "close", None)
        if close is not None:
            steps.append(close)
        steps.append(node.destroy_node)
    for step in steps:
        stopping = stop_requested()
        try:
            step()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception as exc:
            if not (stopping or stop_requested()) and not error:
                error = f"{type(exc).__name__}: {exc}"
    rclpy.try_shutdown()
    return error


#: Period of the no-op timer :func:`run_node` adds to every node (module notes): the longest an
#: idle executor waits before it sees that the context was shut down.
STOP_POLL_S = 0.25


class StopSignals:
    """SIGINT/SIGTERM handlers: the first signal stops the node through rclpy only, a second
    one raises ``KeyboardInterrupt`` (module notes). Install before ``rclpy.init``, so that
    rclpy's handler chains to these rather than to Python's default SIGINT handler. A signal
    while rclpy's handler is not installed (before ``rclpy.init``, after the shutdown) raises
    ``KeyboardInterrupt`` at once: nothing else would stop the process."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: list[int] = []

    def __call__(self, signum: int, _frame: Any) -> None:
        self.received.append(signum)
        if len(self.received) > 1 or not self.rclpy_handles(signum):
            raise KeyboardInterrupt

    @staticmethod
    def rclpy_handles(signum: int) -> bool:
        """True while rclpy's own handler for ``signum`` is installed (it shuts the context
        down, then chains to this one)."""
        from rclpy.signals import SignalHandlerOptions, get_current_signal_handlers_options

        options = get_current_signal_handlers_options()
        return options == SignalHandlerOptions.ALL or (
            options == SignalHandlerOptions.SIGINT and signum == signal.SIGINT) or (
            options == SignalHandlerOptions.SIGTERM and signum == signal.SIGTERM)

    def install(self) -> bool:
        """Install for SIGINT and SIGTERM; False (nothing done) off the main thread."""
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in self.SIGNALS:
            signal.signal(sig, self)
        return True


#: After a managed node reached ``finalized``: spin this long more (the ``change_state``
#: response goes out), then the process exits 0.
FINALIZED_GRACE_S = 0.5


def spin_until_finalized(executor: Any, node: Node) -> None:
    """``executor.spin()`` until the context is shut down or the node (a managed node) is
    ``finalized`` (its ``shutdown`` transition): a finalized node has nothing left to do, so
    its process ends, exit code 0."""
    if not hasattr(node, "settled_state"):  # a plain node: nothing ends it but the stop
        executor.spin()
        return
    finalized_at = None
    while rclpy.ok(context=executor.context):
        executor.spin_once(timeout_sec=STOP_POLL_S)
        if finalized_at is None and getattr(node, "state", "") == "finalized":
            finalized_at = time.monotonic()
        if finalized_at is not None and time.monotonic() - finalized_at > FINALIZED_GRACE_S:
            return


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None,
             executor_factory: Callable[[], Any] = SingleThreadedExecutor) -> int:
    """Create the node, spin it until SIGINT/SIGTERM, clean up; return the exit code.

    0 after SIGINT/SIGTERM (also when the executor, a callback or the clean-up raises because
    the context was shut down under it: see the module notes); 1 with one ``[FATAL]`` line when
    the node cannot start or fails while running.
    """
    StopSignals().install()
    rclpy.init(args=args)
    node = None
    executor = None
    code = 0
    try:
        try:
            executor = executor_factory()  # first: a stop while the node starts leaves it whole
            node = factory()
            node.create_timer(STOP_POLL_S, lambda: None,
                              callback_group=MutuallyExclusiveCallbackGroup())
            executor.add_node(node)
            if node.has_parameter("autostart") and node.get_parameter("autostart").value:
                try:
                    node.bring_up()
                except RuntimeError:  # logged and on /diagnostics; the node stays up
                    pass
        except Exception as exc:
            if not stop_requested():  # start-up failure: say why, exit non-zero
                print(f"[FATAL] {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
                code = 1
        else:
            try:
                spin_until_finalized(executor, node)
            except Exception as exc:
                if not stop_requested():  # a failure while running, not the stop race
                    print(f"[FATAL] {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
                    code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            error = _cleanup(executor, node)
        except KeyboardInterrupt:  # a second signal during the clean-up: stop right away
            error = ""
            rclpy.try_shutdown()
    if error and code == 0:
        print(f"[FATAL] clean-up failed: {error}", file=sys.stderr, flush=True)
        code = 1
    return code
