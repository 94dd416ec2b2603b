"""Signal quality: good / uncertain / bad, ordered so that the worst of several is their max.

Mapping to NAMUR NE 107: bad = failure, uncertain = out of specification / function check /
maintenance required. A virtual sensor's quality is the worst of the qualities of its inputs.
"""

from __future__ import annotations

from enum import IntEnum


class Quality(IntEnum):
    GOOD = 0
    UNCERTAIN = 1
    BAD = 2


# Indexed by the integer quality: the loop keeps qualities as ints and labels them on publish.
LABELS = ("good", "uncertain", "bad")
