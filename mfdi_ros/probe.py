"""An observer node on its own rclpy context, spun in a background thread.

The demo and the graph benchmarks watch a running graph from their own process: a second
context on the graph's domain, one node, a ``SingleThreadedExecutor`` spinning in a daemon
thread (the rclpy pattern of ``executor.spin()`` on a thread while the main thread waits).
Subclasses create their subscriptions and clients on :attr:`node`, then call :meth:`start`.
rclpy is imported only when a probe is made, so importing this module (and the demo's command
line) stays free of it.
"""
from __future__ import annotations

import threading
from typing import Any


class GraphProbe:
    """``node`` named ``name`` on a fresh context of ``domain_id``; :meth:`close` undoes all."""

    def __init__(self, name: str, domain_id: int, threads: int = 1) -> None:
        """``threads`` > 1: a ``MultiThreadedExecutor`` of that many threads (as the diagnosis
        node's, for clients in a reentrant callback group)."""
        import rclpy
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        self.ctx: Any = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node: Any = rclpy.create_node(name, context=self.ctx)
        self.ex: Any = SingleThreadedExecutor(context=self.ctx) if threads <= 1 else \
            MultiThreadedExecutor(num_threads=int(threads), context=self.ctx)
        self.ex.add_node(self.node)
        self._spin = threading.Thread(target=self.ex.spin, daemon=True)

    def start(self) -> None:
        """Spin the executor in the background (after the subscriptions are made)."""
        self._spin.start()

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down."""
        import rclpy

        self.ex.shutdown()
        self._spin.join(timeout=2)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
