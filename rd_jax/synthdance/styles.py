"""The SynthDance styles: one per AIST++ genre code, each with its own movement vocabulary,
dynamics (easing sharpness), stance, phrase structure, tempo range and music.

Tempo: a style owns four music pieces m<code><d>; piece d plays at the AIST Dance DB tempo
(80 + 10 d BPM, House 110 + 5 d) and the style's dance tempo range spans its pieces' tempos.
The four indices always include the AIST++ test piece of the genre (SPEC §1.1).
"""
from __future__ import annotations

from dataclasses import dataclass

from rd_jax.data import aist
from rd_jax.synthdance.moves import MOVES, Stance
from rd_jax.synthdance.music import MusicStyle

# AIST++ test music per genre (SPEC §1.1): these pieces and their dances form the test split.
TEST_MUSIC = {"BR": "mBR0", "PO": "mPO1", "LO": "mLO2", "MH": "mMH3", "LH": "mLH4",
              "HO": "mHO5", "WA": "mWA0", "KR": "mKR2", "JS": "mJS3", "JB": "mJB5"}

# Order in which `--styles N` takes styles: the first four are the default world.
STYLE_ORDER = ("BR", "PO", "HO", "JB", "LO", "KR", "WA", "MH", "LH", "JS")


@dataclass(frozen=True)
class DanceStyle:
    code: str                   # AIST++ genre code
    music_indices: tuple        # the style's pieces m<code><d>
    vocabulary: dict            # body part -> move names the style draws from
    amount_range: tuple         # (low, high) move amplitude factor
    stance: Stance
    easing_power: float         # see moves.ease: 1.6 smooth ... 3.5 sharp hits
    phrase_pattern: str         # phrase letters repeated through a dance, e.g. "AABA"
    music: MusicStyle

    @property
    def music_ids(self) -> tuple:
        return tuple(f"m{self.code}{index}" for index in self.music_indices)

    @property
    def tempo_range(self) -> tuple:
        tempos = [aist.music_tempo(music_id) for music_id in self.music_ids]
        return min(tempos), max(tempos)


def _music(kick, snare, clap, hat, open_hat, bass_steps, bass_wave, chord_steps, harmonics,
           attack, decay, tonic, progression, minor, kick_hz, distortion=0.0) -> MusicStyle:
    return MusicStyle(tuple(kick), tuple(snare), tuple(clap), tuple(hat), tuple(open_hat),
                      tuple(bass_steps), bass_wave, tuple(chord_steps), tuple(harmonics), attack,
                      decay, tonic, tuple(progression), minor, kick_hz, distortion)


EIGHTHS, SIXTEENTHS, OFFBEATS = range(0, 16, 2), range(16), (2, 6, 10, 14)

STYLES = {style.code: style for style in (
    DanceStyle(
        "BR", (0, 1, 2, 3),
        {"legs": ("cross_step", "lunge"), "arms": ("swing", "punch"),
         "torso": ("twist", "chest_pop"), "root": ("quarter_turns", "travel")},
        (0.8, 1.1), Stance(0.35, 0.15, 0.15), 2.2, "AABA",
        _music([0, 8, 10], [4, 12], [], EIGHTHS, [], [0, 3, 8, 10], "saw", [0, 6],
               [1.0, 0.5, 0.3, 0.2], 0.005, 0.25, 57, [0, 0, 3, 5], True, 55.0)),
    DanceStyle(
        "PO", (0, 1, 2, 3),
        {"legs": ("bounce", "heel_twist"), "arms": ("hits", "wave"),
         "torso": ("chest_pop", "head_nod"), "root": ("still", "quarter_turns")},
        (0.8, 1.1), Stance(0.15, 0.1, 0.0), 3.0, "ABAB",
        _music([0, 8], [4, 12], [], SIXTEENTHS, [], [0, 8, 11], "square", [0, 8],
               [1.0, 0.8, 0.6, 0.5, 0.4, 0.3], 0.002, 0.15, 64, [0, 5, 3, 7], True, 65.0)),
    DanceStyle(
        "HO", (2, 3, 4, 5),
        {"legs": ("step_touch", "heel_twist", "bounce"), "arms": ("swing", "wave"),
         "torso": ("hip_sway", "head_nod"), "root": ("travel", "still")},
        (0.8, 1.1), Stance(0.3, 0.1, 0.1), 1.8, "AABB",
        _music([0, 4, 8, 12], [], [4, 12], [], OFFBEATS, [0, 4, 7, 8, 12], "sine", [0, 3, 6, 10],
               [1.0, 0.4, 0.25, 0.1], 0.003, 0.4, 65, [0, 9, 5, 7], False, 50.0)),
    DanceStyle(
        "JB", (2, 3, 4, 5),
        {"legs": ("plie", "kick"), "arms": ("reach", "wave"),
         "torso": ("side_lean", "twist"), "root": ("spin", "still")},
        (0.8, 1.1), Stance(0.05, 0.05, -0.1), 1.6, "ABAC",
        _music([0, 8], [], [4, 12], EIGHTHS, [], [0, 8], "triangle", [0],
               [1.0, 0.2, 0.05], 0.25, 1.5, 62, [0, 7, 9, 5], False, 60.0)),
    DanceStyle(
        "LO", (2, 3, 4, 5),
        {"legs": ("knee_lift", "kick"), "arms": ("point", "pump"),
         "torso": ("chest_pop", "head_nod"), "root": ("still", "quarter_turns")},
        (0.8, 1.1), Stance(0.3, 0.15, 0.1), 2.4, "AABA",
        _music([0, 3, 8], [4, 12], [], EIGHTHS, [6, 14], [0, 3, 7, 8, 11], "saw", [2, 10],
               [1.0, 0.7, 0.5, 0.35, 0.2], 0.01, 0.2, 55, [0, 0, 5, 7], False, 60.0)),
    DanceStyle(
        "KR", (0, 1, 2, 3),
        {"legs": ("stomp", "lunge"), "arms": ("punch", "pump"),
         "torso": ("chest_pop", "twist"), "root": ("still", "travel")},
        (0.9, 1.2), Stance(0.6, 0.3, 0.3), 3.0, "AABA",
        _music([0, 4, 8, 10, 12], [4, 12], [], EIGHTHS, [], [0, 4, 8, 12], "saw", [0, 8],
               [1.0, 0.9, 0.8, 0.7], 0.005, 0.3, 49, [0, 1, 0, 3], True, 45.0, distortion=4.0)),
    DanceStyle(
        "WA", (0, 1, 2, 3),
        {"legs": ("bounce", "step_touch"), "arms": ("whip", "reach"),
         "torso": ("head_nod", "side_lean"), "root": ("still", "quarter_turns")},
        (0.8, 1.1), Stance(0.1, 0.05, -0.05), 3.2, "ABAB",
        _music([0, 4, 8, 12], [4, 12], [], [], OFFBEATS, [0, 2, 4, 6, 8, 10, 12, 14], "square",
               [0, 4, 8, 12], [1.0, 0.3, 0.5, 0.1, 0.3], 0.05, 0.6, 60, [0, 5, 7, 5], False, 55.0)),
    DanceStyle(
        "MH", (0, 1, 2, 3),
        {"legs": ("bounce", "knee_lift"), "arms": ("pump", "swing"),
         "torso": ("chest_pop", "head_nod"), "root": ("travel", "still")},
        (0.8, 1.1), Stance(0.35, 0.15, 0.2), 2.0, "AABA",
        _music([0, 7, 8], [4, 12], [], EIGHTHS, [], [0, 7, 10], "sine", [0, 8],
               [1.0, 0.6, 0.2], 0.02, 0.5, 58, [0, 3, 8, 7], True, 50.0)),
    DanceStyle(
        "LH", (1, 2, 3, 4),
        {"legs": ("step_touch", "bounce"), "arms": ("swing", "hits"),
         "torso": ("hip_sway", "twist"), "root": ("still", "quarter_turns")},
        (0.8, 1.1), Stance(0.4, 0.2, 0.15), 2.4, "ABAB",
        _music([0, 8, 11], [4, 12], [], SIXTEENTHS, [], [0, 8, 11], "saw", [4, 12],
               [1.0, 0.3, 0.3, 0.3], 0.01, 0.3, 53, [0, 3, 5, 3], True, 48.0)),
    DanceStyle(
        "JS", (0, 1, 2, 3),
        {"legs": ("kick", "step_touch"), "arms": ("reach", "hits"),
         "torso": ("hip_sway", "side_lean"), "root": ("spin", "travel")},
        (0.8, 1.1), Stance(0.15, 0.1, 0.0), 2.6, "AABA",
        _music([0, 8], [4, 12], [], EIGHTHS, [], [0, 6, 8], "triangle", [0, 4, 8, 12],
               [1.0, 0.5, 0.4, 0.2], 0.01, 0.35, 63, [0, 4, 9, 5], False, 58.0)),
)}


def check_styles() -> None:
    """Consistency of the table: genre codes, test pieces, moves and a hit on every beat."""
    for code, style in STYLES.items():
        aist.genre_index(code)
        if int(TEST_MUSIC[code][3:]) not in style.music_indices:
            raise ValueError(f"style {code} lacks its test piece {TEST_MUSIC[code]}")
        for part, names in style.vocabulary.items():
            unknown = set(names) - set(MOVES[part])
            if unknown:
                raise ValueError(f"style {code}: unknown {part} moves {sorted(unknown)}")
        if not {0, 4, 8, 12} <= style.music.beat_hits():
            raise ValueError(f"style {code}: some beat carries no kick, snare or clap")


check_styles()
