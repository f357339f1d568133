"""SynthDance: a procedural, style-labelled dance-and-music world written in AIST++ formats.

`python -m rd_jax synthdance --out DIR` writes motions, splits and music that the real
pipeline (preprocess, train, generate, evaluate) reads unchanged. Modules: `moves` (beat-keyed
move primitives and the SMPL body), `music` (numpy synthesis with known beats), `styles` (one
vocabulary, tempo range and sound per genre), `world` (plan, splits, writing; its docstring
says which sequences are paired: situation `sBM` = paired, `sFM` = unpaired).
"""
