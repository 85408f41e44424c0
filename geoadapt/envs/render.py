"""Top-down frames of CarGoal (PIL): arena, goal region, trail, and the car with its wheels."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from geoadapt.envs.dynamics import CarParams

FRAME_SIZE = 400


def render_frame(
    goal: Sequence[float],
    goal_radius: float,
    arena_half_size: float,
    pose: tuple[float, float, float],
    steer: float,
    params: CarParams,
    trail: Sequence[tuple[float, float]] = (),
    extra_goals: Sequence[Sequence[float]] = (),
    size: int = FRAME_SIZE,
) -> np.ndarray:
    """An ``(size, size, 3)`` uint8 frame. The goal region is drawn although the policy never sees it;
    ``extra_goals`` (e.g. base goals) are drawn as hollow circles."""
    scale = size / (2.0 * arena_half_size)

    def px(x: float, y: float) -> tuple[float, float]:
        return (x + arena_half_size) * scale, (arena_half_size - y) * scale

    img = Image.new("RGB", (size, size), (236, 236, 228))
    draw = ImageDraw.Draw(img)
    step = 10.0
    n = int(arena_half_size // step)
    for k in range(-n, n + 1):
        draw.line([px(k * step, -arena_half_size), px(k * step, arena_half_size)], fill=(222, 222, 212))
        draw.line([px(-arena_half_size, k * step), px(arena_half_size, k * step)], fill=(222, 222, 212))
    for g in extra_goals:
        cx, cy = px(*g)
        r = goal_radius * scale
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], outline=(90, 120, 200), width=2)
    cx, cy = px(*goal)
    r = goal_radius * scale
    draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=(120, 200, 120), outline=(40, 130, 40), width=2)
    if len(trail) > 1:
        draw.line([px(x, y) for x, y in trail], fill=(200, 80, 60), width=2)

    x, y, a = pose
    c, s = math.cos(a), math.sin(a)

    def body_pt(u: float, w: float) -> tuple[float, float]:
        return px(x + c * u - s * w, y + s * u + c * w)

    hl, hw = params.length / 2.0, params.width / 2.0
    draw.polygon([body_pt(hl, hw), body_pt(hl, -hw), body_pt(-hl, -hw), body_pt(-hl, hw)], fill=(40, 60, 160))
    wheel_l, wheel_w = 0.7, 0.3
    for u, w, ang in (
        (params.front_axle, hw, steer),
        (params.front_axle, -hw, steer),
        (-params.rear_axle, hw, 0.0),
        (-params.rear_axle, -hw, 0.0),
    ):
        cw, sw = math.cos(ang), math.sin(ang)
        corners = [(du * cw - dw * sw + u, du * sw + dw * cw + w) for du, dw in
                   ((wheel_l, wheel_w), (wheel_l, -wheel_w), (-wheel_l, -wheel_w), (-wheel_l, wheel_w))]
        draw.polygon([body_pt(cu, cw_) for cu, cw_ in corners], fill=(20, 20, 20))
    draw.line([body_pt(0.0, 0.0), body_pt(hl, 0.0)], fill=(250, 220, 60), width=2)
    return np.asarray(img, dtype=np.uint8)
