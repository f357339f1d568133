"""Slow, obviously correct references shared by several test files."""
import numpy as np


def frames_to_next_beat(beats, num_frames, cap):
    """Frames from t to the first beat at or after t, capped (cap where no later beat)."""
    out = []
    for t in range(num_frames):
        later = [b - t for b in beats if b >= t]
        out.append(min(min(later), cap) if later else cap)
    return np.array(out)
