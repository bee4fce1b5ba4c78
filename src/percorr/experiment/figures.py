"""Figures and animations. Everything here reads arrays (or saved results) and writes files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from percorr.types import FloatArray, UInt8Array

__all__ = [
    "contact_sheet",
    "draw_boxes",
    "lane_inset",
    "plot_topdown",
    "save_gif",
    "side_by_side",
    "upscale",
]


def upscale(rgb: UInt8Array, factor: int) -> UInt8Array:
    """Nearest-neighbour upscaling of an ``(H, W, 3)`` image by an integer factor."""
    return np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1)


def _font(size: int = 12) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.truetype("DejaVuSans.ttf", size)
    except OSError:
        return ImageFont.load_default()


def contact_sheet(
    images: Sequence[Sequence[UInt8Array]],
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    scale: int = 3,
    pad: int = 4,
) -> Image.Image:
    """A grid of camera frames with row and column labels.

    ``images[r][c]`` is an ``(H, W, 3) uint8`` frame; rows and columns are labelled.
    """
    rows, cols = len(images), len(images[0])
    h, w = images[0][0].shape[:2]
    h, w = h * scale, w * scale
    left, top = 40, 22
    sheet = Image.new("RGB", (left + cols * (w + pad), top + rows * (h + pad)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    font = _font(14)
    for c, label in enumerate(col_labels):
        draw.text((left + c * (w + pad) + w // 2 - 10, 3), label, fill=(0, 0, 0), font=font)
    for r, label in enumerate(row_labels):
        draw.text((4, top + r * (h + pad) + h // 2 - 8), label, fill=(0, 0, 0), font=font)
        for c in range(cols):
            tile = Image.fromarray(upscale(images[r][c], scale))
            sheet.paste(tile, (left + c * (w + pad), top + r * (h + pad)))
    return sheet


def draw_boxes(
    rgb: UInt8Array,
    boxes: FloatArray,
    labels: Sequence[str] = (),
    scale: int = 3,
    lane_points: Sequence[FloatArray] = (),
    colour: tuple[int, int, int] = (255, 140, 0),
) -> Image.Image:
    """An upscaled frame with boxes ``(N, 4)`` (u_min, v_min, u_max, v_max in source pixels),
    text labels above them, and polylines ``(M, 2)`` (u, v) such as fitted lane boundaries."""
    img = Image.fromarray(upscale(rgb, scale))
    draw = ImageDraw.Draw(img)
    font = _font(11)
    for pts in lane_points:
        if len(pts) >= 2:
            draw.line(
                [(float(u) * scale, float(v) * scale) for u, v in pts], fill=(0, 255, 255), width=2
            )
    for i, box in enumerate(np.atleast_2d(boxes)):
        if not np.all(np.isfinite(box)):
            continue
        u0, v0, u1, v1 = (float(b) * scale for b in box)
        draw.rectangle([u0, v0, u1, v1], outline=colour, width=2)
        if i < len(labels):
            draw.text((u0, max(0.0, v0 - 13)), labels[i], fill=colour, font=font)
    return img


def save_gif(
    frames: Sequence[Image.Image | UInt8Array], path: str | Path, fps: float = 20.0
) -> Path:
    """Write an animated GIF (looping) from PIL images or ``(H, W, 3) uint8`` arrays."""
    pil = [f if isinstance(f, Image.Image) else Image.fromarray(f) for f in frames]
    if not pil:
        raise ValueError("no frames to write")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    pil[0].save(
        out,
        save_all=True,
        append_images=pil[1:],
        duration=round(1000.0 / fps),
        loop=0,
        optimize=False,
    )
    return out


def plot_topdown(
    centre: FloatArray,
    lane_width: float,
    ego_xy: FloatArray,
    lead_xy: FloatArray,
    path: str | Path,
    title: str = "",
    events: Sequence[tuple[float, float, str]] = (),
) -> Path:
    """Top-down plot of the lane (centre ``(K, 3)`` x, y, yaw), ego and lead paths ``(T, 2)``.

    ``events`` are ``(x, y, label)`` markers (e.g. where a violation happened).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6))
    cx, cy, cyaw = centre[:, 0], centre[:, 1], centre[:, 2]
    nx, ny = -np.sin(cyaw), np.cos(cyaw)
    for d, style in ((-0.5 * lane_width, "-"), (0.5 * lane_width, "--"), (1.5 * lane_width, "-")):
        ax.plot(cx + d * nx, cy + d * ny, style, color="0.4", lw=0.8)
    ax.plot(lead_xy[:, 0], lead_xy[:, 1], color="tab:red", lw=1.2, label="lead")
    ax.plot(ego_xy[:, 0], ego_xy[:, 1], color="tab:blue", lw=1.2, label="ego")
    for x, y, label in events:
        ax.plot([x], [y], "kx", ms=8)
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def lane_inset(
    true_state: FloatArray,
    y: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    x_hat: FloatArray,
    height: int,
    width: int = 180,
    d_f_max: float = 80.0,
    lane_width: float = 3.5,
) -> Image.Image:
    """A top-down lane-frame view of one step of the corrected observer.

    Horizontal: lateral offset (left of the lane centre to the left), vertical: distance ahead
    up to ``d_f_max``. The ego sits at the bottom at its true ``d_L`` (grey car); the lead at its
    true ``d_F`` (grey). The predicted set is the blue box spanned by its ``d_L`` interval (at the
    ego) and ``d_F`` interval (ahead); h's observation is the green cross and the corrector's
    choice ``x_hat`` the blue dot, each at ``(d_L, d_F)``. All inputs are ``(7,)`` state rows or
    ``(3,)`` observations ``(theta, d_L, d_F)`` for ``y``.
    """
    from percorr.types import D_F, D_L, Y_D_F, Y_D_L

    img = Image.new("RGB", (width, height), (245, 245, 245))
    draw = ImageDraw.Draw(img)
    half = 0.75 * lane_width * 1.2
    bottom = height - 20

    def px(d_l: float, d_f: float) -> tuple[float, float]:
        u = width / 2 - d_l / half * (width / 2)  # left positive is drawn to the left
        v = bottom - np.clip(d_f, 0.0, d_f_max) / d_f_max * (bottom - 30)
        return float(u), float(v)

    for side in (-0.5, 0.5):
        u, _ = px(side * lane_width, 0.0)
        draw.line([(u, 28), (u, bottom + 10)], fill=(60, 60, 60), width=2)
    lo_u, _ = px(float(upper[D_L]), 0.0)
    hi_u, _ = px(float(lower[D_L]), 0.0)
    top_v = px(0.0, float(upper[D_F]))[1]
    low_v = px(0.0, float(lower[D_F]))[1]
    draw.rectangle([lo_u, top_v, hi_u, low_v], outline=(30, 90, 200), width=2)
    draw.rectangle([lo_u, bottom - 3, hi_u, bottom + 3], fill=(120, 160, 230))
    car_w = 2.0 / half * (width / 2)
    eu, ev = px(float(true_state[D_L]), 0.0)
    draw.rectangle([eu - car_w / 2, ev - 6, eu + car_w / 2, ev + 6], outline=(90, 90, 90), width=2)
    lu, lv = px(0.0, float(true_state[D_F]))
    if true_state[D_F] <= d_f_max:
        draw.rectangle([lu - car_w / 2, lv - 6, lu + car_w / 2, lv + 6], fill=(150, 150, 150))
    gu, gv = px(float(y[Y_D_L]), float(min(y[Y_D_F], d_f_max)))
    draw.line([(gu - 5, bottom - 5), (gu + 5, bottom + 5)], fill=(20, 160, 40), width=2)
    draw.line([(gu - 5, bottom + 5), (gu + 5, bottom - 5)], fill=(20, 160, 40), width=2)
    if y[Y_D_F] <= d_f_max:
        draw.line([(lu - 5, gv), (lu + 5, gv)], fill=(20, 160, 40), width=2)
    hu, hv = px(float(x_hat[D_L]), float(x_hat[D_F]))
    draw.ellipse([hu - 4, bottom - 4, hu + 4, bottom + 4], fill=(30, 90, 200))
    draw.ellipse([lu - 4, hv - 4, lu + 4, hv + 4], fill=(30, 90, 200))
    font = _font(10)
    draw.text((3, 1), "grey: truth   green: h", fill=(0, 0, 0), font=font)
    draw.text((3, 13), "blue: set M^-1(y), x^ (dot)", fill=(30, 90, 200), font=font)
    label = f"x^: d_L {x_hat[D_L]:+.2f} m, d_F {min(x_hat[D_F], 999):.0f} m"
    draw.text((3, height - 13), label, fill=(30, 90, 200), font=font)
    return img


def side_by_side(left: Image.Image, right: Image.Image) -> Image.Image:
    """Two images next to each other (the right one padded to the left one's height)."""
    out = Image.new("RGB", (left.width + right.width, max(left.height, right.height)), "white")
    out.paste(left, (0, 0))
    out.paste(right, (left.width, 0))
    return out
