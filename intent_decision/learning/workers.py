"""Training environments, one per subprocess (or in the caller's process), stepped
independently of each other. The ``subprocess`` and ``hybrid`` env layouts use them as
below; the default ``collectors`` layout (:mod:`~intent_decision.learning.collectors`)
holds an in-process :class:`EnvWorkers` in each of its collector processes.

A gymnasium vector env steps all its sub-envs together, so the learner's inference for
the next step waits for the slowest env and the envs wait for the inference. Here each
env has its own pipe: the collector sends env ``e`` its action as soon as it is
computed and then works on env ``e + 1`` while ``e`` simulates, so with two cores
the predictor and policy run while the other env steps (see
:meth:`~intent_decision.learning.rollout.RolloutCollector.collect`).

With ``in_process`` the first envs run in the learner's own process instead (the
``hybrid`` layout: one env here and one in a subprocess keep two cores busy with two
processes, where the pipes' wake-ups between three processes cost more than they hid).

There is no autoreset: a finished env returns its final observation and stays there
until the collector resets it with the next training seed, so Gymnasium's autoreset
modes do not come into it at all.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import traceback
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

EnvFactory = Callable[[], gymnasium.Env]
StepResult = tuple[np.ndarray, float, bool, bool, Any]
"""``(obs float32, reward, terminated, truncated, info["outcome"] or None)``."""


def _step(env: gymnasium.Env, action: int) -> StepResult:
    obs, reward, terminated, truncated, info = env.step(action)
    outcome = info.get("outcome") if isinstance(info, dict) else None
    return np.asarray(obs, np.float32), float(reward), bool(terminated), bool(truncated), outcome


def _reset(env: gymnasium.Env, seed: int | None) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    return np.asarray(obs, np.float32)


Handler = Callable[[str, Any], Any]
"""A served process's commands: ``handler(cmd, arg)`` returns the reply's payload."""


def serve(
    conn: Any,
    parent_end: Any,
    setup: Callable[[], tuple[Handler, Callable[[], None] | None]],
    ready: bool,
) -> None:
    """The child side of a :class:`ForkedWorker`: ``setup()`` gives the command handler
    and a clean-up (or None); every ``(cmd, arg)`` received is answered with
    ``("ok", handler(cmd, arg))`` until ``"close"``. An exception, in the set-up or a
    command, is answered with ``("error", traceback)`` and ends the process; with
    ``ready`` the set-up's success is announced with ``("ok", None)``."""
    parent_end.close()  # (fork) so that the parent's exit ends this recv with EOF
    cleanup = None
    try:
        handler, cleanup = setup()
        if ready:
            conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            conn.send(("ok", handler(cmd, arg)))
    except (KeyboardInterrupt, EOFError):
        pass
    except Exception:  # reported to the parent, which raises it
        with contextlib.suppress(OSError):
            conn.send(("error", traceback.format_exc()))
    finally:
        if cleanup is not None:
            cleanup()
        conn.close()


class ForkedWorker:
    """A child process serving commands over its own pipe (see :func:`serve`).

    :param name: how errors name it (``"<name> failed: <traceback>"``).
    :param setup: run in the child; returns ``(handler, cleanup)``. Picklable unless the
        start method is ``fork`` (the default where it exists).
    :param ready: the child announces a successful set-up, and :meth:`receive` waits for
        it before anything else.
    """

    def __init__(
        self,
        name: str,
        setup: Callable[[], tuple[Handler, Callable[[], None] | None]],
        ready: bool = True,
        start_method: str | None = None,
    ) -> None:
        self.name = name
        if start_method is None:
            start_method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=serve, args=(child, self._conn, setup, ready), daemon=True)
        self._proc.start()
        child.close()

    def send(self, cmd: str, arg: Any = None) -> None:
        """Send a command; :meth:`receive` gets its answer."""
        self._conn.send((cmd, arg))

    def receive(self) -> Any:
        """The next answer's payload; a ``RuntimeError`` for an error or a dead child."""
        try:
            status, payload = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"{self.name} died (its process exited)") from None
        if status == "error":
            raise RuntimeError(f"{self.name} failed:\n{payload}")
        return payload

    def call(self, cmd: str, arg: Any = None) -> Any:
        """:meth:`send` and :meth:`receive`."""
        self.send(cmd, arg)
        return self.receive()

    def close(self) -> None:
        """Ask the child to stop; terminate it if it has not within 5 s."""
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send(("close", None))
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.terminate()
        self._conn.close()


def _env_setup(factory: EnvFactory) -> tuple[Handler, Callable[[], None]]:
    env = factory()

    def handle(cmd: str, arg: Any) -> Any:
        if cmd == "step":
            return _step(env, arg)
        if cmd == "reset":
            return _reset(env, arg)
        raise ValueError(f"unknown command {cmd!r}")

    return handle, env.close


class EnvWorkers:
    """``n_envs`` environments from ``factory``, each stepped on its own.

    :param factory: picklable env constructor (e.g.
        :func:`~intent_decision.learning.rollout.scenario_env_factory`).
    :param n_envs: number of environments.
    :param asynchronous: one subprocess per env (default); ``False`` runs them in this
        process (tests, debugging).
    :param in_process: with ``asynchronous``, how many of the envs (the first ones) run
        in this process anyway: their :meth:`step_async` steps at once, so start the
        subprocess envs' steps first (``hybrid`` collection, see
        :class:`~intent_decision.learning.rollout.RolloutCollector`).
    """

    def __init__(
        self,
        factory: EnvFactory,
        n_envs: int,
        asynchronous: bool = True,
        in_process: int = 0,
    ) -> None:
        self.num_envs = int(n_envs)
        self.asynchronous = bool(asynchronous)
        self.in_process = self.num_envs if not self.asynchronous else int(in_process)
        if not 0 <= self.in_process <= self.num_envs:
            raise ValueError(f"in_process must be in [0, {self.num_envs}], got {in_process}")
        self._envs: list[gymnasium.Env] = [factory() for _ in range(self.in_process)]
        self._pending: list[StepResult | None] = [None] * self.num_envs
        # fork (as gymnasium's AsyncVectorEnv): works from scripts without a main guard;
        # the children only simulate (numpy), they never touch torch's thread pools
        self._workers = [
            ForkedWorker(f"training env {e}", functools.partial(_env_setup, factory))
            for e in range(self.in_process, self.num_envs)
        ]
        try:
            for worker in self._workers:
                worker.receive()  # each env built (or its error reported)
        except BaseException:
            self.close()
            raise

    def reset(self, e: int, seed: int | None) -> np.ndarray:
        """Reset env ``e`` with ``seed``; returns its first observation (blocking)."""
        if e < self.in_process:
            return _reset(self._envs[e], seed)
        return self._workers[e - self.in_process].call("reset", seed)

    def step_async(self, e: int, action: int) -> None:
        """Start one step of env ``e``; collect it with :meth:`step_wait`."""
        if e < self.in_process:
            self._pending[e] = _step(self._envs[e], int(action))
            return
        self._workers[e - self.in_process].send("step", int(action))

    def step_wait(self, e: int) -> StepResult:
        """The result of env ``e``'s pending step."""
        if e < self.in_process:
            result, self._pending[e] = self._pending[e], None
            if result is None:
                raise RuntimeError(f"env {e}: step_wait without step_async")
            return result
        return self._workers[e - self.in_process].receive()

    def close(self) -> None:
        for env in self._envs:
            env.close()
        for worker in self._workers:
            worker.close()
        self._envs, self._workers = [], []
