"""Training environments, stepped independently of each other in the process of the
:class:`~intent_decision.learning.rollout.RolloutCollector` that holds them, and the
forked child processes of the training (:class:`ForkedWorker`).

Every collector process of the ``collectors`` env layout
(:mod:`~intent_decision.learning.collectors`: the learner's and the forked ones), and
every Ray actor of the ``ray`` layout, holds an :class:`EnvWorkers` with its slice of
the run's envs. A :class:`ForkedWorker` is a child process serving commands over its
own pipe: the forked collector processes and the predictor's subprocess
(:mod:`~intent_decision.learning.predictor_worker`).

There is no autoreset: a finished env returns its final observation and stays there
until the collector resets it with the next training seed, so Gymnasium's autoreset
modes do not come into it at all.
"""

from __future__ import annotations

import contextlib
import copy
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


class EnvWorkers:
    """``n_envs`` environments from ``factory``, in this process, each stepped on its own
    (:meth:`step_async` steps at once, :meth:`step_wait` returns its result).

    :param factory: env constructor (picklable for the ``ray`` layout, e.g.
        :func:`~intent_decision.learning.rollout.scenario_env_factory`). An error in it
        propagates, after the envs built so far are closed.
    :param n_envs: number of environments.
    """

    def __init__(self, factory: EnvFactory, n_envs: int) -> None:
        self.num_envs = int(n_envs)
        self._envs: list[gymnasium.Env] = []
        self._pending: list[StepResult | None] = [None] * self.num_envs
        try:
            for _ in range(self.num_envs):
                self._envs.append(factory())
        except BaseException:
            self.close()
            raise

    def scenario_name(self) -> str:
        """The name of the scenario the envs run."""
        return str(self._envs[0].unwrapped.scenario.name)

    def reset(self, e: int, seed: int | None) -> np.ndarray:
        """Reset env ``e`` with ``seed``; returns its first observation."""
        return _reset(self._envs[e], seed)

    def step_async(self, e: int, action: int) -> None:
        """Step env ``e``; :meth:`step_wait` returns the result."""
        self._pending[e] = _step(self._envs[e], int(action))

    def step_wait(self, e: int) -> StepResult:
        """The result of env ``e``'s pending step."""
        result, self._pending[e] = self._pending[e], None
        if result is None:
            raise RuntimeError(f"env {e}: step_wait without step_async")
        return result

    def snapshot(self, e: int) -> gymnasium.Env:
        """A deep copy of env ``e`` as it stands (mid-episode: its simulator, vehicles and
        random generator), for a checkpoint; the env itself is left untouched.

        :raises RuntimeError: if env ``e`` has a step pending (its result not yet taken).
        """
        if self._pending[e] is not None:
            raise RuntimeError(f"env {e}: snapshot with a step pending")
        return copy.deepcopy(self._envs[e])

    def restore(self, e: int, env: gymnasium.Env) -> None:
        """Replace env ``e`` by ``env`` (a :meth:`snapshot`, kept as given: pass a copy to
        restore the same snapshot twice); the replaced env is closed."""
        old, self._envs[e] = self._envs[e], env
        self._pending[e] = None
        if old is not env:
            old.close()

    def close(self) -> None:
        for env in self._envs:
            env.close()
        self._envs = []
