"""Simulated world with environmental conditions: stereo rendering, the dataset format.

Reproduces the experiment of paper 000 (Section III): one indoor route driven under four
conditions (mid-day / night x blinds open / closed), with the changes on the window side.
See ``docs/sim.md``.
"""

#: Bumped whenever the renderer, textures or lighting change what a given world file and seed
#: look like; include it in the cache key of anything derived from rendered images (maps).
APPEARANCE_VERSION = 6
