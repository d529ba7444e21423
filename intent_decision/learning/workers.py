"""Training environments, one per subprocess (or in the caller's process), stepped
independently of each other. The ``subprocess`` and ``hybrid`` env layouts use them as
below; the default ``collectors`` layout (:mod:`~intent_decision.learning.collectors`)
holds an in-process :class:`EnvWorkers` in each of its collector processes.

A gymnasium vector env steps all its sub-envs together, so the learner's inference for
the next step waits for the slowest env and the envs wait for the inference. Here each
env has its own pipe: the collector sends env ``e`` its action as soon as it is
computed and then works on env ``e + 1`` while ``e`` simulates, so on a 2-core machine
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


def _worker(conn, factory: EnvFactory) -> None:
    env = None
    try:
        env = factory()
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "step":
                conn.send(("ok", _step(env, arg)))
            elif cmd == "reset":
                conn.send(("ok", _reset(env, arg)))
            elif cmd == "close":
                break
    except KeyboardInterrupt:
        pass
    except Exception:  # reported to the learner, which raises it
        conn.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()
        conn.close()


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
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        self._pending: list[StepResult | None] = [None] * self.num_envs
        if self.in_process == self.num_envs:
            return
        # fork (as gymnasium's AsyncVectorEnv): works from scripts without a main guard;
        # the children only simulate (numpy), they never touch torch's thread pools
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        for _ in range(self.num_envs - self.in_process):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, factory), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        try:
            for e in range(self.in_process, self.num_envs):
                self._receive(e)  # each env built (or its error reported)
        except BaseException:
            self.close()
            raise

    def _receive(self, e: int) -> Any:
        try:
            status, payload = self._conns[e - self.in_process].recv()
        except EOFError:
            raise RuntimeError(f"training env {e} died (its subprocess exited)") from None
        if status == "error":
            raise RuntimeError(f"training env {e} failed:\n{payload}")
        return payload

    def reset(self, e: int, seed: int | None) -> np.ndarray:
        """Reset env ``e`` with ``seed``; returns its first observation (blocking)."""
        if e < self.in_process:
            return _reset(self._envs[e], seed)
        self._conns[e - self.in_process].send(("reset", seed))
        return self._receive(e)

    def step_async(self, e: int, action: int) -> None:
        """Start one step of env ``e``; collect it with :meth:`step_wait`."""
        if e < self.in_process:
            self._pending[e] = _step(self._envs[e], int(action))
            return
        self._conns[e - self.in_process].send(("step", int(action)))

    def step_wait(self, e: int) -> StepResult:
        """The result of env ``e``'s pending step."""
        if e < self.in_process:
            result, self._pending[e] = self._pending[e], None
            if result is None:
                raise RuntimeError(f"env {e}: step_wait without step_async")
            return result
        return self._receive(e)

    def close(self) -> None:
        for env in self._envs:
            env.close()
        for conn in self._conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(("close", None))
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._envs, self._conns, self._procs = [], [], []
