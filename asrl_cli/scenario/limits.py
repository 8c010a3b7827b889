"""Upper bounds on what a scenario may ask for, each with the reason it is where it is.

A scenario file is input from anyone: an alias bomb, a billion robots or a horizon of 1e9 steps
must be refused at load time with a position, not found out as a hang or a MemoryError deep in
a run. Every bound lives here, once; the loader, the expression parser and the schema (whose
field descriptions quote them, so `asrl docs` and `asrl schema` show them) import them.
The shipped scenarios use a small fraction of each.
"""

from __future__ import annotations

# --------------------------------------------------------------------------- YAML documents

MAX_DOCUMENT_BYTES = 128 * 1024
"""Text of one scenario, its `extends` bases included (shipped ones: < 5 KiB)."""

MAX_DOCUMENT_FILES = 32
"""Files one scenario may load through `extends` (each base counted every time it is named)."""

MAX_YAML_VALUES = 2000
"""Keys and values (mappings, lists and scalars) of one scenario with its bases, aliases
expanded (shipped ones: about 210). They are counted while each file is composed, so an alias
bomb ("billion laughs") is refused before any of it is built. ruamel.yaml reads a value in
about 0.5 ms on a busy 2-core machine (a list of 6000 took 5 s to refuse at 5000): 2000 values
stay around a second."""

MAX_YAML_DEPTH = 32
"""Nesting of mappings and lists (scenarios nest 6 deep)."""

MAX_TRACK_BYTES = 1024 * 1024
"""Text of one track file (`asrl track import` writes a point every 0.25 m: about 160 KiB per
km of track). Large tracks are legitimate but slow to read: 250 KiB (6600 points) took 17 s."""

MAX_TRACK_VALUES = 200_000
"""Values of one track file, aliases expanded (5 per point): an alias bomb in a track is refused
as fast as in a scenario."""

MAX_TRACK_LENGTH_M = 25_000.0
"""Length of a track's centerline (the shipped general track: 165 m; the longest race circuits
about 21 km). The track's geometry tables sample it every 5 cm."""

MAX_TRACK_CHOICES = 16
"""Tracks a racing scenario may draw from per episode (`world.track: {choice: [...]}`). Every
one is loaded with its raceline and geometry tables when the env is built (a 5 km circuit:
seconds and a few MB each)."""

# --------------------------------------------------------------------------- expressions

MAX_EXPRESSION_CHARS = 2000
"""Length of one expression (the longest shipped one has 90 characters); `where:` names
sub-expressions, so long formulas can be split."""

# --------------------------------------------------------------------------- sizes and horizons

MAX_AGENTS = 16
"""Robots of a navigation world, opponents of a racing world. QP rows, observations and the
generated C code of the filters grow with the square of it: building a navigation env for 10
robots took 110 s of one-time C compilation and 0.7 GB, for 20 robots 400 s and 4.6 GB."""

MAX_VECTOR_SIZE = 16
"""Size of one state or input vector of a dynamics model."""

MAX_STATE_DIM = 32
"""Total state size of a model (the MPC is unrolled in C, its size grows with the cube)."""

MAX_INPUT_DIM = 8
"""Total input size of a model (shipped models: 2); the safety QP and the MPC are dense in it."""

MAX_SUBSTEPS = 100
"""Integration steps per world step (world dt / model dt_s): the step is unrolled symbolically."""

MAX_MPC_HORIZON = 50
"""Steps of the nominal MPC (paper: 10 and 12): it is unrolled in generated C code."""

MAX_EPISODE_STEPS = 1_000_000
"""Simulation steps of one episode (navigation timeout_steps; racing timeout_s / dt_s; shipped:
150 and 1500)."""

MAX_FRAME_SKIP = 1000
"""Simulation steps per decision."""

MAX_BARRIERS = 32
"""Barriers of one scenario; each is compiled to casadi and C."""

MAX_LIDAR_BEAMS = 10_000
"""LiDAR beams (F1TENTH: 1080); every beam is ray-cast each control step."""

MAX_SAMPLE_TRIES = 100_000
"""Rejection-sampling tries per start or goal."""

MAX_SOLVER_ITERATIONS = 1_000_000
"""osqp iterations per QP."""

MAX_SQP_ITERATIONS = 50
"""Re-linearisations of the barrier rows per control step."""

MAX_NEIGHBOURS = MAX_AGENTS
"""Observed neighbours (at most the other agents there can be)."""

MAX_OBSTACLES = 64
"""Static obstacles of a navigation world (world.obstacles) and observed obstacles. Each is a
row of every `for_each: obstacle` barrier in the ego's QP and in every other robot's compiled
filter, and 4 observation values."""

MAX_POLYGON_VERTICES = 256
"""Vertices of one polygon obstacle: every vertex's edge is tested for entry every step."""

MAX_BARRIER_ORDER = 4
"""`order:` of a higher-order barrier (the shipped models have relative degree 1 or 2): each
order substitutes the one-step prediction into the barrier once more, so its row and the
generated C code grow with it. A barrier has at most MAX_BARRIER_ORDER - 1 `inner:` terms."""

# --------------------------------------------------------------------------- training

MAX_TRAIN_STEPS = 10_000_000_000
"""Env steps of one training run (paper: 1M)."""

MAX_BATCH = 1 << 20
"""Transitions per update, num_envs * steps_per_env (paper: 8192): the rollout buffer holds
them all in memory."""

MAX_ENVS = 256
"""Parallel training envs, rollout workers and torch threads."""

MAX_REPLAY = 10_000_000
"""Transitions in an off-policy replay buffer (the authors': 1M); it is allocated up front, at
the observation size times 8 bytes per transition and more."""

MAX_HIDDEN = 4096
"""Width of one hidden layer (paper: 64)."""

MAX_LAYERS = 16
"""Hidden layers of one network (paper: 2)."""

MAX_FRAME_STACK = 64
"""Frames stacked into one observation (paper: 5)."""

MAX_EPOCHS = 1000
"""PPO epochs and minibatches per update (paper: 10 and 32)."""

MAX_EVAL_EPISODES = 100_000
"""Episodes of one evaluation during training (paper: 20)."""
