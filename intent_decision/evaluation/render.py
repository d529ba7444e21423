"""Render one episode to a GIF (or MP4 where imageio has an ffmpeg plugin), as in Fig. 3.

Ego green, SVs blue (crashed red): highway-env's own colours. The trajectory of every
vehicle so far is drawn coloured by speed (matplotlib ``plasma``: purple slow -> yellow
fast, over ``[0, max target speed]``).

Extra drawing for other modules (e.g. predicted trajectories of the predictor):

* ``predicted``: per decision step, a list of ``(T, 2)`` arrays of world ``(x, y)``
  points; either a sequence indexed by step or a callable ``predicted(env, step)``;
  drawn as white polylines with dots;
* ``overlay(frame, env, step)``: called on every frame, ``frame`` an ``(H, W, 3)`` uint8
  array (writable); return a new array or ``None`` (in-place). Use
  :func:`world_to_pixels` to place world points on the frame.

Only imageio's pillow plugin is installed here (no ``imageio-ffmpeg``, no network), so an
``.mp4`` request is written as ``.gif`` next to it (the returned path says which).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from PIL import Image, ImageDraw

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.policies import Policy, start_episode
from intent_decision.scenarios import get_scenario, make_env
from intent_decision.scenarios.envs import ID_ATTR

Overlay = Callable[[np.ndarray, gymnasium.Env, int], "np.ndarray | None"]
Predicted = Sequence[Sequence[np.ndarray]] | Callable[[gymnasium.Env, int], Sequence[np.ndarray]]


def world_to_pixels(env: gymnasium.Env, points: np.ndarray) -> np.ndarray:
    """World ``(N, 2)`` points [m] -> pixel ``(N, 2)`` (column, row) of the last frame."""
    surface = env.unwrapped.viewer.sim_surface
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.array([surface.pos2pix(float(x), float(y)) for x, y in pts], dtype=float)


def _speed_colours(speeds: np.ndarray, v_max: float, cmap_name: str) -> np.ndarray:
    from matplotlib import colormaps

    cmap = colormaps[cmap_name]
    return (cmap(np.clip(speeds / max(v_max, 1e-6), 0.0, 1.0))[:, :3] * 255).astype(np.uint8)


def _draw_polyline(draw: ImageDraw.ImageDraw, pix: np.ndarray, colours, width: int) -> None:
    for k in range(len(pix) - 1):
        colour = tuple(int(c) for c in (colours[k] if len(colours) > 1 else colours[0]))
        draw.line([tuple(pix[k]), tuple(pix[k + 1])], fill=colour, width=width)


def _draw_histories(draw, env, history: dict, v_max: float, colormap: str) -> None:
    """Each vehicle's driven path so far, coloured by its speed."""
    for points in history.values():
        if len(points) > 1:
            arr = np.array(points)
            pix = world_to_pixels(env, arr[:, :2])
            _draw_polyline(draw, pix, _speed_colours(arr[:-1, 2], v_max, colormap), 2)


def _draw_predictions(draw, env, preds) -> None:
    """Predicted futures as white dotted lines."""
    for traj in preds:
        pix = world_to_pixels(env, np.asarray(traj)[:, :2])
        _draw_polyline(draw, pix, [(255, 255, 255)], 1)
        for px, py in pix:
            draw.ellipse([px - 1.5, py - 1.5, px + 1.5, py + 1.5], fill=(255, 255, 255))


def render_episode(
    scenario: str,
    policy: str | Policy,
    seed: int,
    out_path: str | Path,
    *,
    overlay: Overlay | None = None,
    predicted: Predicted | None = None,
    trajectories: bool = True,
    colormap: str = "plasma",
    fps: int | None = None,
    max_steps: int | None = None,
    **env_overrides: Any,
) -> dict[str, Any]:
    """Run one episode of ``scenario`` with ``policy`` from ``seed`` and write it.

    :param out_path: ``.gif`` or ``.mp4`` (``.mp4`` falls back to ``.gif`` without ffmpeg).
    :param fps: frames per second (default: the policy frequency, i.e. real time).
    :param max_steps: stop after this many decision steps.
    :returns: ``{"path", "frames", "outcome", "time", "format"}``.
    """
    config = get_scenario(scenario).with_overrides(**env_overrides)
    pol = load_policy(policy, scenario) if isinstance(policy, str) else policy
    env = make_env(scenario, render_mode="rgb_array", **env_overrides)
    v_max = float(max(config.target_speeds))
    history: dict[int, list[tuple[float, float, float]]] = {}
    frames: list[np.ndarray] = []

    def record() -> None:
        for v in env.unwrapped.road.vehicles:
            vid = getattr(v, ID_ATTR, None)
            if vid is not None:
                history.setdefault(int(vid), []).append(
                    (float(v.position[0]), float(v.position[1]), float(v.speed))
                )

    def frame(step: int) -> None:
        image = env.render()
        env.unwrapped.enable_auto_render = False  # no wasted intermediate renders
        img = Image.fromarray(np.ascontiguousarray(image))
        draw = ImageDraw.Draw(img)
        if trajectories:
            _draw_histories(draw, env, history, v_max, colormap)
        if predicted is not None:
            preds = (
                predicted(env, step)
                if callable(predicted)
                else (predicted[step] if step < len(predicted) else [])
            )
            _draw_predictions(draw, env, preds)
        array = np.array(img)
        if overlay is not None:
            result = overlay(array, env, step)
            if result is not None:
                array = np.asarray(result, dtype=np.uint8)
        frames.append(array)

    try:
        table, info = env.reset(seed=int(seed))
        start_episode(pol, env, seed)
        record()
        frame(0)
        step = 0
        while max_steps is None or step < max_steps:
            table, _, terminated, truncated, info = env.step(int(pol.act(table)))
            step += 1
            record()
            frame(step)
            if terminated or truncated:
                break
    finally:
        env.close()
    path = _write(frames, Path(out_path), fps or config.policy_frequency)
    return {
        "path": str(path),
        "frames": len(frames),
        "outcome": info.get("outcome"),
        "time": info.get("time"),
        "format": path.suffix.lstrip("."),
    }


def _write(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401

            imageio.mimsave(path, frames, fps=fps)
            return path
        except ImportError:
            path = path.with_suffix(".gif")
    if path.suffix.lower() != ".gif":
        raise ValueError(f"unsupported video format {path.suffix!r}: use .gif or .mp4")
    imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
    return path
