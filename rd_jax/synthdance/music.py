"""Numpy music synthesis with known beat times.

A piece is a loop of 4/4 bars on a 16-step grid: drums (kick, snare, clap, closed and open hats)
from a per-style pattern, a bass line and a chord instrument whose timbre (harmonic profile,
attack, decay) is the style's. Every beat carries a kick, snare or clap, so onset detection
finds the beat grid; chords change on bar lines, also beats.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STEPS_PER_BEAT = 4
STEPS_PER_BAR = 16
AUDIO_SR = 22050


@dataclass(frozen=True)
class MusicStyle:
    """How a style's music sounds. Step lists index the 16 sixteenths of a bar."""

    kick: tuple
    snare: tuple
    clap: tuple
    hat: tuple
    open_hat: tuple
    bass_steps: tuple
    bass_wave: str                # "sine" | "saw" | "square" | "triangle"
    chord_steps: tuple
    chord_harmonics: tuple        # relative amplitude of harmonics 1, 2, 3, ...
    chord_attack_s: float
    chord_decay_s: float
    tonic_midi: int               # key of the style (pieces transpose it a little)
    progression: tuple            # chord roots, semitones from the tonic, one per bar
    minor: bool
    kick_pitch_hz: float
    distortion: float             # 0 = clean, else tanh drive on the bass

    def beat_hits(self) -> set:
        """Steps that carry a kick, snare or clap."""
        return set(self.kick) | set(self.snare) | set(self.clap)


def _wave(kind: str, phase: np.ndarray) -> np.ndarray:
    """Periodic waveform of `phase` (radians), amplitude 1."""
    cycle = (phase / (2 * np.pi)) % 1.0
    if kind == "sine":
        return np.sin(phase)
    if kind == "saw":
        return 2.0 * cycle - 1.0
    if kind == "square":
        return np.where(cycle < 0.5, 1.0, -1.0)
    if kind == "triangle":
        return 4.0 * np.abs(cycle - 0.5) - 1.0
    raise ValueError(f"unknown waveform {kind!r}")


def _midi_hz(note: float) -> float:
    return 440.0 * 2.0 ** ((note - 69) / 12)


def _kick(sr: int, pitch_hz: float) -> np.ndarray:
    t = np.arange(int(0.25 * sr)) / sr
    frequency = pitch_hz * (1.0 + 2.0 * np.exp(-t / 0.02))   # pitch drop gives the thump
    phase = 2 * np.pi * np.cumsum(frequency) / sr
    return np.sin(phase) * np.exp(-t / 0.08)


def _noise_burst(sr: int, rng, length_s: float, decay_s: float, highpass: bool) -> np.ndarray:
    t = np.arange(int(length_s * sr)) / sr
    noise = rng.standard_normal(len(t))
    if highpass:
        noise = np.diff(noise, prepend=0.0)  # first difference: a crude high-pass (hats)
    return noise * np.exp(-t / decay_s)


def _snare(sr: int, rng) -> np.ndarray:
    t = np.arange(int(0.2 * sr)) / sr
    return 0.6 * _noise_burst(sr, rng, 0.2, 0.05, False) + 0.5 * np.sin(2 * np.pi * 190 * t) * np.exp(-t / 0.04)


def _clap(sr: int, rng) -> np.ndarray:
    burst = _noise_burst(sr, rng, 0.15, 0.03, True)
    out = burst.copy()
    for delay_s in (0.01, 0.02):  # the three quick slaps of a clap
        shift = int(delay_s * sr)
        out[shift:] += 0.7 * burst[:-shift]
    return out


def _tone(sr: int, frequency: float, length_s: float, harmonics, wave: str, attack_s: float,
          decay_s: float) -> np.ndarray:
    t = np.arange(int(length_s * sr)) / sr
    signal = sum(amplitude * _wave(wave, 2 * np.pi * frequency * (k + 1) * t)
                 for k, amplitude in enumerate(harmonics) if amplitude)
    envelope = np.minimum(1.0, t / max(attack_s, 1e-3)) * np.exp(-t / decay_s)
    return signal * envelope


def _place(track: np.ndarray, sound: np.ndarray, at_s: float, sr: int, gain: float) -> None:
    start = int(round(at_s * sr))
    if start >= len(track):
        return
    stop = min(len(track), start + len(sound))
    track[start:stop] += gain * sound[:stop - start]


def beat_times(bpm: float, first_beat_s: float, duration_s: float) -> np.ndarray:
    """(B,) seconds of the beats first_beat_s + k 60 / bpm, k >= 0, that lie before duration_s."""
    period = 60.0 / bpm
    count = max(int(np.floor((duration_s - first_beat_s) / period)) + 1, 0)
    times = first_beat_s + period * np.arange(count)
    return times[times < duration_s]


def synthesize_piece(style: MusicStyle, bpm: float, duration_s: float, first_beat_s: float,
                     transpose: int, rng: np.random.Generator, sr: int = AUDIO_SR):
    """Render one piece.

    Args:
      style: the style's MusicStyle; bpm: tempo; duration_s: length in seconds;
      first_beat_s: time of beat 0 (the first downbeat); transpose: semitones added to the key.
    Returns:
      samples (round(duration_s * sr),) float32 in [-0.9, 0.9] and
      beat_times (B,) float64 seconds of every beat inside the piece (see `beat_times`).
    """
    num_samples = int(round(duration_s * sr))
    track = np.zeros(num_samples)
    beat_s = 60.0 / bpm
    step_s = beat_s / STEPS_PER_BEAT
    kick, snare, clap = _kick(sr, style.kick_pitch_hz), _snare(sr, rng), _clap(sr, rng)
    hat = _noise_burst(sr, rng, 0.05, 0.012, True)
    open_hat = _noise_burst(sr, rng, 0.2, 0.06, True)
    third = 3 if style.minor else 4
    num_bars = int(np.ceil((duration_s - first_beat_s) / (beat_s * 4)))
    chords, basses = {}, {}  # rendered once per chord root of the progression
    for offset in set(style.progression):
        root = style.tonic_midi + transpose + offset
        chords[offset] = sum(_tone(sr, _midi_hz(root + interval), 4 * beat_s, style.chord_harmonics,
                                   "sine", style.chord_attack_s, style.chord_decay_s)
                             for interval in (0, third, 7))
        bass = _tone(sr, _midi_hz(root - 24), 2 * step_s, (1.0,), style.bass_wave, 0.005, step_s)
        basses[offset] = np.tanh(style.distortion * bass) / np.tanh(style.distortion) if style.distortion else bass
    for bar in range(num_bars):
        chord_offset = style.progression[bar % len(style.progression)]
        # (steps it plays on, sound, gain, louder on the beat?), mixed in this order
        voices = ((style.kick, kick, 0.9, True), (style.snare, snare, 0.9, False),
                  (style.clap, clap, 0.7, False), (style.hat, hat, 0.12, True),
                  (style.open_hat, open_hat, 0.06, False), (style.bass_steps, basses[chord_offset], 0.3, False),
                  (style.chord_steps, chords[chord_offset], 0.08, False))
        for step in range(STEPS_PER_BAR):
            at = first_beat_s + (bar * STEPS_PER_BAR + step) * step_s
            accent = 1.0 if step % STEPS_PER_BEAT == 0 else 0.6
            for steps, sound, gain, accented in voices:
                if step in steps:
                    _place(track, sound, at, sr, gain * accent if accented else gain)
    track *= 0.9 / max(np.max(np.abs(track)), 1e-9)
    return track.astype(np.float32), beat_times(bpm, first_beat_s, duration_s)
