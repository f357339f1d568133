"""Named evaluation protocols (SPEC §5): every setting papers silently disagree on.

A protocol fixes the frame rate, which frames are scored, Bailando's zero start, the GT set,
the beat detector and its sigma. Its `describe()` dict is printed and stored with every result
so two numbers are only ever compared under the same protocol.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rd_jax.errors import ConfigError, plural
from rd_jax.evaluation import features

BEAT_DIRECTIONS = ("motion", "music")


@dataclasses.dataclass(frozen=True)
class Protocol:
    name: str
    fps: int
    seed_frames: int  # frames skipped at the start (the seed motion)
    frames: int | None  # frames scored after the seed; None = all remaining
    zero_start: bool  # shift every sequence so frame 0's root joint is at the origin (Bailando)
    gt_set: str  # which ground truth the protocol's published numbers use
    gt_splits: tuple[str, ...] | None  # AIST++ crossmodal splits of that set (minus the ignore list)
    beat_direction: str  # "motion": mean over kinematic beats (FACT); "music": over music beats (Bailando)
    beat_sigma: float  # in frames at `fps`
    beat_order: int | None = None  # argrelextrema order of the kinematic beats (motion direction)
    beat_root_relative: bool = False  # kinematic beats on root-relative joints
    beat_smoothing_sigma: float | None = None  # Gaussian smoothing of the speed (music direction)
    style_frames: tuple[int, int] | None = None  # [start, stop) scored by Acc_S; None = the scored crop
    kinetic_variant: str = "aistpp"

    def __post_init__(self):
        if self.beat_direction not in BEAT_DIRECTIONS:
            raise ValueError(f"beat_direction must be one of {BEAT_DIRECTIONS}, got {self.beat_direction!r}")
        if self.kinetic_variant not in features.KINETIC_VARIANTS:
            raise ValueError(f"unknown kinetic variant {self.kinetic_variant!r}")
        if self.seed_frames < 0 or (self.frames is not None and self.frames < 3):
            raise ValueError(f"{self.name}: seed frames must be >= 0 and scored frames >= 3")

    @property
    def score_range(self) -> tuple[int, int | None]:
        """[start, stop) of the scored frames (stop None = to the end)."""
        stop = None if self.frames is None else self.seed_frames + self.frames
        return self.seed_frames, stop

    @property
    def style_range(self) -> tuple[int, int | None]:
        return self.style_frames if self.style_frames is not None else self.score_range

    def with_crop(self, seed_frames=None, frames="keep") -> "Protocol":
        """The same protocol with the scored crop overridden (frames None = all remaining).

        An overridden crop is part of the name so it cannot pass for the preset.
        """
        seed = self.seed_frames if seed_frames is None else int(seed_frames)
        count = self.frames if frames == "keep" else frames
        if (seed, count) == (self.seed_frames, self.frames):
            return self
        label = "all" if count is None else str(count)
        return dataclasses.replace(self, name=f"{self.name}[seed={seed},frames={label}]",
                                   seed_frames=seed, frames=count)

    def describe(self) -> dict:
        """JSON-ready summary, printed and stored with every result."""
        summary = dataclasses.asdict(self)
        summary["score_range"] = list(self.score_range)
        summary["style_range"] = list(self.style_range)
        return summary

    def summary_line(self) -> str:
        """The settings in one line; the GT actually used is the result's inputs (its gt_set is
        only the one behind the protocol's published numbers)."""
        start, stop = self.score_range
        beats = (f"kinematic beats order {self.beat_order}"
                 f"{' root-relative' if self.beat_root_relative else ''}"
                 if self.beat_direction == "motion"
                 else f"mean over music beats, speed smoothed sigma {self.beat_smoothing_sigma:g}")
        return (f"protocol {self.name}: {self.fps} fps, frames [{start}:{'' if stop is None else stop}]"
                f"{', zero start' if self.zero_start else ''}, "
                f"BeatAlign {beats}, sigma {plural(self.beat_sigma, 'frame')}, kinetic {self.kinetic_variant}")


PROTOCOLS = {
    "robustdancer": Protocol(
        name="robustdancer", fps=20, seed_frames=40, frames=400, zero_start=False,
        gt_set="AIST++ train minus ignore list (952)", gt_splits=("train",),
        beat_direction="motion", beat_sigma=1.0, beat_order=3, beat_root_relative=True,
        style_frames=(40, 400)),
    "fact": Protocol(
        name="fact", fps=60, seed_frames=120, frames=1200, zero_start=False,
        gt_set="AIST++ all minus ignore list", gt_splits=("train", "val", "test"),
        beat_direction="motion", beat_sigma=3.0, beat_order=10),
    "bailando": Protocol(
        name="bailando", fps=60, seed_frames=0, frames=1200, zero_start=True,
        gt_set="as given with --gt", gt_splits=None,
        beat_direction="music", beat_sigma=3.0, beat_smoothing_sigma=5.0),
}


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


def crop(joints, frame_range, zero_start=False) -> np.ndarray:
    """Frames [start, stop) of (T, J, 3) joints, optionally shifted so frame 0's root is at 0."""
    start, stop = frame_range
    cropped = np.asarray(joints)[start:stop]
    if zero_start and len(cropped):
        cropped = cropped - cropped[:1, :1]
    return cropped
