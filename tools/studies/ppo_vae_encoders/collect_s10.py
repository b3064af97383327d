"""Session 10 frames for the encoder screen (issue 15): one KukaGrasp collection per call.

``python collect_s10.py POLICY N SEED`` collects up to N frames (48x48, 5 objects, 20 steps
an episode, as ``collect.py``) into ``datasets/enc10/``. Each episode is flushed as it ends,
so the run may be stopped at any time (``timeout``): the partial dataset is what the screen
uses, and the same command resumes it.
"""

import sys

from collect import collect_one

if __name__ == "__main__":
    collect_one(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), root="datasets/enc10")
