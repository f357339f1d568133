"""rd_jax.errors.plural: the one way every message says a count."""
import numpy as np

from rd_jax.errors import plural
from rd_jax.evaluation import protocols


def test_one_thing_is_singular_and_every_other_count_plural():
    assert plural(1, "frame") == "1 frame"
    assert plural(0, "frame") == "0 frames"
    assert plural(40, "frame") == "40 frames"
    assert plural(1.0, "second") == "1 second"
    assert plural(2.5, "second") == "2.5 seconds"
    assert plural(np.int64(1), "dance") == "1 dance"
    assert plural(1234567, "value") == "1234567 values"
    assert plural(1, "process", "processes") == "1 process"
    assert plural(3, "process", "processes") == "3 processes"


def test_the_protocol_line_says_sigma_1_frame():
    assert ", sigma 1 frame, " in protocols.get_protocol("robustdancer").summary_line()
