"""Session 11 frames for the encoder screen (issue 15): session 10's frames, with object masks.

``python collect_s11.py POLICY N SEED`` collects up to N frames into ``datasets/enc11/`` as
``collect_s10.py`` does (48x48, 5 objects, 20 steps an episode, episode ``k`` seeded
``SEED + k``), with ``KukaGraspEnv(object_mask=True)``: each row also stores ``object_ids``,
the uint8 48x48 map of which object each pixel shows. The option changes neither the frames
nor the random draws, so with session 10's seeds and its frame counts (scripted 3,319,
random 18,088) this is the session-10 dataset frame for frame, plus the masks. Each episode
is flushed as it ends; the same command resumes a stopped collection.
"""

import sys

from collect import collect_one

if __name__ == "__main__":
    policy, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    collect_one(policy, n, seed, root="datasets/enc11", env_kwargs={"object_mask": True})
