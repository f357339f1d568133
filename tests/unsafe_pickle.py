"""What the restricted unpicklers (AIST++ motion files, torch checkpoints) must refuse."""
import os


class Exploit:
    """Pickles as a call of os.system that creates `marker`: the file exists only if loading ran code."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)
