"""``flexjoint report BAG --animate``: a video of the run (the arm, the constraints, the desired
path and the contact forces), MP4 through the ffmpeg binary that the ``imageio-ffmpeg`` wheel
ships, GIF through Pillow (matplotlib's own dependency) where there is no ffmpeg or the output
is named ``*.gif``.

Frame k shows the run at t₀ + k · speed / fps (the sample at or before it): the links (base,
elbow, tip), the tip's trail over the last ``TRAIL_S`` seconds, the desired tip p_d and the
nominal p_nc (Section 5), each constraint's boundary with its forbidden side shaded, and each
contact force λᵢ nᵢ as an arrow at the tip (scaled so that the largest of the run is
``FORCE_ARROW_M`` long). Frames are drawn by matplotlib (Agg) and streamed to the encoder, so
the memory does not grow with the run (but for GIF, which Pillow assembles in memory).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from flexjoint_bag import BagError, BagReader
from flexjoint_common.model import build_model
from flexjoint_common.schema import ConfigError
from flexjoint_control.config import load_control_config
from flexjoint_tools.report import RunArrays
from flexjoint_tools.run_arrays import _config_path, read_run_arrays

__all__ = ["AnimationResult", "animate_bag", "check_options", "render"]

Array = NDArray[np.float64]
TRAIL_S = 2.0  # tip trail shown [s]
FORCE_ARROW_M = 0.25  # length of the largest contact force's arrow [m]
SIZE_PX = (640, 480)  # frame size (even, as H.264 in yuv420p needs)
DPI = 100
AXES = (0.1, 0.1, 0.87, 0.82)  # the plot's place in the frame (room for the axis labels)
FORCE_SHOWN_N = 0.05  # forces below this are not written in the title


@dataclass(frozen=True, slots=True)
class AnimationResult:
    """What :func:`animate_bag` wrote."""

    path: Path
    frames: int
    fps: float
    speed: float
    wall_s: float  # time to render and encode

    def __str__(self) -> str:
        return (f"animation: {self.path} ({self.frames} frames at {self.fps:g} fps, speed "
                f"{self.speed:g}x, rendered in {self.wall_s:.1f} s)")  # fmt: skip


def _ffmpeg() -> str | None:
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the wheel's binary is missing and none is on PATH
        return None


def frame_indices(t: Array, speed: float, fps: float) -> NDArray[np.int64]:
    """Index of the sample shown in each frame: the last one at or before t₀ + k speed / fps."""
    if not len(t):
        return np.zeros(0, np.int64)
    n = math.floor((t[-1] - t[0]) * fps / speed + 1e-9) + 1
    times = t[0] + np.arange(n) * (speed / fps)
    return np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 1)


def _frames(ra: RunArrays, elbow: Array, idx: NDArray[np.int64]) -> Iterator[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the samples ``idx``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(SIZE_PX[0] / DPI, SIZE_PX[1] / DPI), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes(AXES)
    pts = np.concatenate([ra.tip, elbow, np.zeros((1, 2)), ra.p_d, ra.p_nc])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0) - 0.15, pts.max(axis=0) + 0.15
    span = max(hi - lo) / 2
    mid = (lo + hi) / 2
    aspect = SIZE_PX[0] / SIZE_PX[1] * AXES[2] / AXES[3]
    ax.set_xlim(mid[0] - span * aspect, mid[0] + span * aspect)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    _draw_constraints(ax, ra)
    ax.plot(ra.p_nc[:, 0], ra.p_nc[:, 1], color="0.75", lw=1, ls=":", label="nominal p_nc")
    ax.plot(ra.p_d[:, 0], ra.p_d[:, 1], color="tab:green", lw=1, ls="--", alpha=0.6,
            label="desired p_d")  # fmt: skip
    (trail,) = ax.plot([], [], color="tab:blue", lw=1, alpha=0.7, label="tip")
    (arm,) = ax.plot([], [], color="k", lw=4, marker="o", ms=6, solid_capstyle="round")
    (desired,) = ax.plot([], [], "x", color="tab:green", ms=9, mew=2)
    ax.legend(loc="upper right", fontsize=7)
    title = ax.set_title("", fontsize=9)
    lam = np.maximum(np.nan_to_num(ra.lambda_, nan=0.0), 0.0)
    normals = ra.normals if ra.normals is not None else np.zeros((lam.shape[1], 2))
    # arrows scaled on the sustained forces (the 95th percentile of those in contact), not on
    # the impacts' short peaks, which are drawn clipped to twice that length
    held = lam[lam > FORCE_SHOWN_N]
    f_ref = float(np.percentile(held, 95)) if held.size else 0.0
    scale = FORCE_ARROW_M / f_ref if f_ref > 0 else 0.0
    arrows = ax.quiver(np.zeros(len(normals)), np.zeros(len(normals)), np.zeros(len(normals)),
                       np.zeros(len(normals)), angles="xy", scale_units="xy", scale=1,
                       color="tab:red", width=0.006)  # fmt: skip
    phases = ra.phase_at()
    trail_n = max(1, round(TRAIL_S / float(np.median(np.diff(ra.t))))) if len(ra.t) > 1 else 1
    width, height = canvas.get_width_height()
    moving = (trail, arm, desired, arrows, title)
    for artist in moving:  # drawn per frame over the static background (blitting)
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    for k in idx.tolist():
        arm.set_data([0.0, elbow[k, 0], ra.tip[k, 0]], [0.0, elbow[k, 1], ra.tip[k, 1]])
        k0 = max(0, k - trail_n)
        trail.set_data(ra.tip[k0 : k + 1, 0], ra.tip[k0 : k + 1, 1])
        desired.set_data([ra.p_d[k, 0]], [ra.p_d[k, 1]])
        arrows.set_offsets(np.repeat(ra.tip[k : k + 1], len(normals), axis=0))
        vec = normals * np.minimum(lam[k] * scale, 2 * FORCE_ARROW_M)[:, None]
        arrows.set_UVC(vec[:, 0], vec[:, 1])
        forces = ", ".join(f"λ_{n} {v:.1f} N"
                           for n, v in zip(ra.constraint_names, lam[k], strict=True)
                           if v >= FORCE_SHOWN_N)  # fmt: skip
        title.set_text(f"t = {ra.t[k] - ra.t[0]:6.2f} s   {phases[k]}" + (f"   {forces}"
                       if forces else ""))  # fmt: skip
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        yield np.asarray(canvas.buffer_rgba()).reshape(height, width, 4)[:, :, :3]


def _draw_constraints(ax, ra: RunArrays) -> None:
    """Each constraint's boundary nᵀp + o = 0, its forbidden side (nᵀp + o < 0) shaded."""
    if ra.normals is None or ra.offsets is None:
        return
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    for name, n, o in zip(ra.constraint_names, ra.normals, ra.offsets, strict=True):
        poly = _clip_halfplane(box, -n, -o)  # the points with nᵀp + o <= 0
        if len(poly) >= 3:
            ax.fill(poly[:, 0], poly[:, 1], color="0.85", zorder=0)
        d = np.array([-n[1], n[0]])
        p0 = -o * n / float(n @ n)
        line = p0[None, :] + np.array([-10.0, 10.0])[:, None] * d[None, :]
        ax.plot(line[:, 0], line[:, 1], color="0.3", lw=1.5)
        at = np.clip(p0 + 0.35 * d, [x0, y0], [x1, y1])  # beside the boundary, off the base
        ax.annotate(name, at, fontsize=8, color="0.3", xytext=(3, 3), textcoords="offset points")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)


def _clip_halfplane(poly: Array, n: Array, o: float) -> Array:
    """The convex polygon ``poly`` clipped to nᵀp + o >= 0 (Sutherland-Hodgman)."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        fa, fb = n @ a + o, n @ b + o
        if fa >= 0:
            out.append(a)
        if fa * fb < 0:
            out.append(a + (b - a) * fa / (fa - fb))
    return np.array(out)


def check_options(speed: float, fps: float) -> None:
    """ConfigError naming the option for a speed or frame rate that cannot be rendered."""
    if not (math.isfinite(speed) and speed > 0):
        raise ConfigError("--speed", f"must be a finite number > 0, got {speed!r}")
    if not (math.isfinite(fps) and 0 < fps <= 120):
        raise ConfigError("--fps", f"must be in (0, 120], got {fps!r}")


def render(
    ra: RunArrays, elbow: Array, out: Path, *, speed: float = 1.0, fps: float = 30.0,
    max_frames: int | None = None,
) -> AnimationResult:  # fmt: skip
    """Write the animation of ``ra`` (``elbow``: the elbow's position at each sample) to
    ``out``: MP4 unless ``out`` ends in ``.gif`` or no ffmpeg is found (then GIF)."""
    check_options(speed, fps)
    if len(ra.t) == 0:
        raise BagError("the bag holds no joint_states sample to animate")
    idx = frame_indices(ra.t, speed, fps)
    if max_frames is not None:
        idx = idx[:max_frames]
    ffmpeg = _ffmpeg()
    if out.suffix.lower() != ".gif" and ffmpeg is None:
        out = out.with_suffix(".gif")
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    frames = _frames(ra, elbow, idx)
    if out.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f).quantize(colors=64) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:], loop=0,
                       duration=round(1000 / fps))  # fmt: skip
    else:
        import imageio_ffmpeg

        writer = imageio_ffmpeg.write_frames(
            str(out), SIZE_PX, fps=fps, codec="libx264", pix_fmt_out="yuv420p", quality=6,
            macro_block_size=16, ffmpeg_log_level="error",
        )  # fmt: skip
        writer.send(None)
        try:
            for f in frames:
                writer.send(np.ascontiguousarray(f))
        finally:
            writer.close()
    return AnimationResult(out, len(idx), fps, speed, time.perf_counter() - t0)


def animate_bag(
    bag: Path, out: Path | None = None, config: Path | None = None, *, speed: float = 1.0,
    fps: float = 30.0, ra: RunArrays | None = None, max_frames: int | None = None,
) -> AnimationResult:  # fmt: skip
    """The animation of the run recorded in ``bag`` (default ``BAG/report/animation.mp4``);
    ``ra``: its arrays if read already."""
    if ra is None:
        ra, _ = read_run_arrays(bag, config)
    model = build_model(load_control_config(_config_path(BagReader(bag), config)).arm)
    l1 = getattr(model, "l1", None)
    if l1 is None:
        raise BagError(f"{bag}: the animation draws two-link arms only")
    elbow = l1 * np.column_stack([np.cos(ra.q[:, 0]), np.sin(ra.q[:, 0])])
    out = out if out is not None else bag / "report" / "animation.mp4"
    return render(ra, elbow, out, speed=speed, fps=fps, max_frames=max_frames)
