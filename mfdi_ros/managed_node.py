"""The managed-node base of every mfdi node (``rclpy.lifecycle``; docs/contracts.md §4).

The state machine is ROS 2's managed-node one (``lifecycle_msgs``): a node starts
``unconfigured``; ``configure`` → ``inactive``; ``activate`` → ``active``; ``deactivate`` →
``inactive``; ``cleanup`` → ``unconfigured``; ``shutdown`` from any of them → ``finalized``.
Any supervisor drives it through the standard services ``~/change_state``, ``~/get_state``,
``~/get_available_states``, ``~/get_available_transitions`` and watches ``~/transition_event``
(rclpy creates them); the project's own one is ``mfdi lifecycle`` (:mod:`mfdi_ros.lifecycle`).

A node fills in four hooks, and the base does the rest:

* :meth:`ManagedNode.configure` reads and checks the parameters, loads map and unit and creates
  the (lifecycle) publishers and the node's ``/diagnostics`` tasks. Any exception, or a
  parameter value refused at start-up (:class:`~mfdi_ros.node_common.Params` ``errors``), makes
  the transition return FAILURE: the node stays ``unconfigured``, logs ``configure failed:
  <reason>`` and reports it on ``/diagnostics`` (status ``"<node>: lifecycle"``, ERROR), until a
  ``configure`` succeeds.
* :meth:`ManagedNode.activate` starts the subscriptions, services and timers, each created
  through :meth:`ManagedNode.while_active` (the base destroys them on ``deactivate``); the
  lifecycle publishers are enabled after it.
* :meth:`ManagedNode.deactivate` stops what ``activate`` started beyond those (worker input).
* :meth:`ManagedNode.release` drops what ``configure`` made (``cleanup``; also ``shutdown``).

The ``/diagnostics`` updater and the ``"<node>: lifecycle"`` status run in every state, so a
supervisor sees why a node is not configured; the node's own statuses exist from ``configure``
to ``cleanup``.
"""
from __future__ import annotations

from typing import Any

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer

from mfdi_ros import diagnostics as diag
from mfdi_ros.node_common import Params

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class ManagedNode(LifecycleNode):
    """An mfdi lifecycle node: ``configure`` / ``activate`` / ``deactivate`` / ``release`` hooks
    (module notes), declared parameters in :attr:`params`, ``/diagnostics`` in :attr:`updater`.
    """

    def __init__(self, node_name: str, *, hardware_id: str = "mfdi", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.params = Params(self, defer_errors=True)
        self.params.declare("autostart", False, "configure and activate at start-up (a node run "
                            "by hand; a supervisor leaves it false)", read_only=True)
        #: why the last transition failed ('' after a successful one)
        self.lifecycle_error = ""
        #: successful transitions so far, by name (configure, activate, ...)
        self.transitions: dict[str, int] = {}
        self._active: list[Any] = []
        self._configured_publishers: list[Any] = []
        self._settled = "unconfigured"  # the last state outside a transition
        self.updater = diag.Updater(self, hardware_id=hardware_id)
        self.updater.add("lifecycle", self._lifecycle_status)

    # -- the hooks a node fills in ----------------------------------------------------------
    def configure(self) -> None:
        """Read and check parameters, load map and unit; raise saying why not."""

    def activate(self) -> None:
        """Start subscriptions, services and timers (through :meth:`while_active`)."""

    def deactivate(self) -> None:
        """Stop taking input beyond the entities of :meth:`while_active`."""

    def release(self) -> None:
        """Drop what :meth:`configure` made."""

    # -- helpers -----------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """The current state's label: unconfigured, inactive, active or finalized (or a
        transition's: configuring, activating, ...)."""
        return str(self._state_machine.current_state[1])

    @property
    def settled_state(self) -> str:
        """The state the node is in or, during a transition, the state it came from (after
        the transition callback, the state it ends in)."""
        return self._settled

    def while_active(self, entity: Any) -> Any:
        """Record a subscription, service or timer made by :meth:`activate`; it is destroyed
        on ``deactivate``. Returns ``entity``."""
        self._active.append(entity)
        return entity

    def configured_publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        """A lifecycle publisher (publishes only while active), destroyed on ``cleanup``."""
        pub = self.create_lifecycle_publisher(msg_type, topic, qos)
        self._configured_publishers.append(pub)
        return pub

    def _destroy_active(self) -> None:
        for entity in reversed(self._active):
            if isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            elif isinstance(entity, Service):
                self.destroy_service(entity)
            elif isinstance(entity, Timer):
                entity.cancel()
                self.destroy_timer(entity)
        self._active.clear()

    def _release_all(self) -> None:
        self.release()
        for pub in self._configured_publishers:
            self.destroy_lifecycle_publisher(pub)
        self._configured_publishers.clear()
        self.updater.clear()
        self.updater.add("lifecycle", self._lifecycle_status)

    def _done(self, transition: str) -> TransitionCallbackReturn:
        self.lifecycle_error = ""
        self.transitions[transition] = self.transitions.get(transition, 0) + 1
        self._settled = self.state_after(transition)
        self.get_logger().info(f"{transition}: now {self._settled}")
        self.updater.force_update()
        return SUCCESS

    @staticmethod
    def state_after(transition: str) -> str:
        return {"configure": "inactive", "activate": "active", "deactivate": "inactive",
                "cleanup": "unconfigured", "shutdown": "finalized"}[transition]

    def _failed(self, transition: str, exc: BaseException) -> TransitionCallbackReturn:
        self.lifecycle_error = f"{transition} failed: {type(exc).__name__}: {exc}"
        self.get_logger().error(self.lifecycle_error)
        self.updater.force_update()
        return FAILURE

    def _lifecycle_status(self, st: diag.Status) -> None:
        if self.lifecycle_error:
            st.summary(diag.ERROR, self.lifecycle_error)
        else:
            st.summary(diag.OK, self._settled)
        st.add("state", self._settled)
        for name, count in self.transitions.items():
            st.add(name, count)

    # -- the transitions ---------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            if self.params.errors:
                raise ValueError("; ".join(self.params.errors.values()))
            self.configure()
        except Exception as exc:
            try:
                self._release_all()
            except Exception as again:  # report the first reason, not the clean-up's
                self.get_logger().warning(f"release after a failed configure: {again!r}")
            return self._failed("configure", exc)
        return self._done("configure")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.activate()
        except Exception as exc:
            self._destroy_active()
            return self._failed("activate", exc)
        super().on_activate(state)  # enables the lifecycle publishers
        return self._done("activate")

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        super().on_deactivate(state)
        self._destroy_active()
        self.deactivate()
        return self._done("deactivate")

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release_all()
        return self._done("cleanup")

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: deactivate if active, release if configured."""
        if state.label == "active":
            self.on_deactivate(state)
        if state.label in ("active", "inactive"):
            self._release_all()
        return self._done("shutdown")

    def bring_up(self) -> None:
        """``configure`` then ``activate`` in this process (``autostart``, in-process tests);
        ``RuntimeError`` with the node's reason when one fails."""
        for name, trigger in (("configure", self.trigger_configure),
                              ("activate", self.trigger_activate)):
            if trigger() != SUCCESS:
                raise RuntimeError(self.lifecycle_error or f"{name} failed")

    def close(self) -> None:
        """Shut down from any state (``run_node`` calls it before destroying the node)."""
        if self.state in ("unconfigured", "inactive", "active"):
            self.trigger_shutdown()
