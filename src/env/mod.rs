//! The D4RL Maze2D environment, without MuJoCo.
