"""What ships inside the package: the bundled model and the demo's CC0 music clips."""
from __future__ import annotations

import pathlib
from typing import NamedTuple

ASSETS = pathlib.Path(__file__).resolve().parent / "assets"
BUNDLED_MODEL = ASSETS / "bundled_model"
MUSIC_DIR = ASSETS / "music"


class Clip(NamedTuple):
    file: str   # in MUSIC_DIR
    style: str  # genre code it is danced in unless another style is asked for


# The style of each clip: the genre whose music it sounds most like (amen break -> breaking).
BUNDLED_CLIPS = {
    "amen": Clip("loop_amen_full.flac", "BR"),
    "tabla": Clip("loop_tabla.flac", "PO"),
    "safari": Clip("loop_safari.flac", "HO"),
}
DEFAULT_CLIP = "amen"
