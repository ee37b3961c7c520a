"""Times the Maze2D-large step under MuJoCo's Python bindings, the peer of `cargo bench --bench env`.

Builds the MJCF that D4RL's `point_maze(LARGE_MAZE)` produces (spec: shared maze2d.md section 2.1)
and measures (a) raw `mj_step` calls in free space and (b) the full D4RL env step (clip the action,
clip the velocity through set_state + mj_forward, then mj_step), median of five runs, one thread.
Exits 0 with a message when the `mujoco` package is not installed.
"""
import os
import platform
import statistics
import sys
import time

try:
    import mujoco
    import numpy as np
except ImportError:
    print("mujoco (and numpy) not installed: pip install mujoco==2.3.7 numpy; skipping")
    sys.exit(0)

LARGE = ["############", "#OOOO#OOOOO#", "#O##O#O#O#O#", "#OOOOOO#OOO#", "#O####O###O#",
         "#OO#O#OOOOO#", "##O#O#O#O###", "#OO#OOO#OGO#", "############"]


def mjcf():
    walls = "".join(
        f'<geom name="wall_{r}_{c}" conaffinity="1" type="box" pos="{r + 1.0} {c + 1.0} 0" '
        f'size="0.5 0.5 0.2" material=""/>'.replace(' material=""', "")
        for r, row in enumerate(LARGE) for c, ch in enumerate(row) if ch == "#")
    return f"""<mujoco model="point_maze">
<compiler inertiafromgeom="true" angle="radian" coordinate="local"/>
<option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
<default><joint damping="1" limited="false"/>
<geom friction=".5 .1 .1" density="1000" margin="0.002" condim="1" contype="2" conaffinity="1"/></default>
<worldbody>
<geom name="ground" type="plane" conaffinity="0" contype="1" pos="0 0 -0.1" size="40 40 0.25"/>
<body name="particle" pos="1.2 1.2 0">
<geom name="particle_geom" type="sphere" size="0.1" contype="1" conaffinity="1"/>
<site name="particle_site" pos="0 0 0" size="0.2"/>
<joint name="ball_x" type="slide" pos="0 0 0" axis="1 0 0"/>
<joint name="ball_y" type="slide" pos="0 0 0" axis="0 1 0"/>
</body>
{walls}
</worldbody>
<actuator><motor joint="ball_x" ctrlrange="-1 1" ctrllimited="true" gear="100"/>
<motor joint="ball_y" ctrlrange="-1 1" ctrllimited="true" gear="100"/></actuator>
</mujoco>"""


def machine():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main():
    model = mujoco.MjModel.from_xml_string(mjcf())
    data = mujoco.MjData(model)
    n = 200_000
    print(f"machine: {machine()}; mujoco {mujoco.__version__}")

    def raw():
        data.qpos[:] = (3.0, 6.0)
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        t = time.perf_counter()
        for i in range(n):
            u = 0.25 if (i // 10) % 2 == 0 else -0.25
            data.ctrl[0] = u
            data.ctrl[1] = -u
            mujoco.mj_step(model, data)
        return time.perf_counter() - t

    def env_step():
        data.qpos[:] = (3.0, 6.0)
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        t = time.perf_counter()
        for i in range(n):
            u = 0.25 if (i // 10) % 2 == 0 else -0.25
            a = np.clip(np.array([u, -u]), -1.0, 1.0)
            data.qvel[:] = np.clip(data.qvel, -5.0, 5.0)
            mujoco.mj_forward(model, data)
            data.ctrl[:] = a
            mujoco.mj_step(model, data)
            _obs = np.concatenate([data.qpos, data.qvel]).ravel()
        return time.perf_counter() - t

    for name, f in (("raw mj_step", raw), ("D4RL env step", env_step)):
        secs = statistics.median(f() for _ in range(5))
        print(f"{name}: {n / secs / 1e6:.3f} M steps/s ({secs / n * 1e9:.0f} ns/step)")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
