//! The environment loop of gymnasium's `MujocoEnv` for Hopper-v4 and Walker2d-v4 on MuJoCo.
//!
//! One [`LocomotionEnv::step`] is gymnasium's `step`: write the action into `ctrl`, call
//! `mj_step` [`FRAME_SKIP`] times, call `mj_rnePostConstraint` (gymnasium does so that force
//! quantities such as `cacc` are current), then compute the forward velocity, reward, observation
//! and health from the new state. A reset is `mj_resetData`, the noisy qpos/qvel, `mj_forward`.

use mujoco_rs::prelude::*;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::LocomotionError;
use super::task::{
    FRAME_SKIP, HEALTHY_REWARD, MAX_EPISODE_STEPS, OBS_VELOCITY_CLIP, RESET_NOISE_SCALE, Task,
    Unhealthy, control_cost,
};

/// The result of one environment step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// The observation after the step, `qpos[1..] ++ clip(qvel, −10, 10)`.
    pub obs: Vec<f64>,
    /// `Δx/dt + 1 − control cost`.
    pub reward: f64,
    /// The forward velocity `Δx/dt` of the root.
    pub x_velocity: f64,
    /// Whether the new state is unhealthy (the episode ends).
    pub terminated: bool,
    /// Whether this step reached the 1000-step limit.
    pub truncated: bool,
    /// The broken health rule, when terminated.
    pub unhealthy: Option<Unhealthy>,
}

/// Hopper-v4 or Walker2d-v4 on its own MuJoCo model and data.
pub struct LocomotionEnv {
    task: Task,
    data: MjData<Box<MjModel>>,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    dt: f64,
    steps: usize,
    ctrl_f32: Vec<f32>,
}

impl std::fmt::Debug for LocomotionEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocomotionEnv")
            .field("task", &self.task)
            .field("steps", &self.steps)
            .field("qpos", &self.qpos())
            .field("qvel", &self.qvel())
            .finish()
    }
}

impl LocomotionEnv {
    /// Compiles the task's model and sets the initial state (`qpos0`, zero velocity) without
    /// noise, as gymnasium's constructor does before its first reset.
    ///
    /// # Errors
    /// [`LocomotionError::Model`] if MuJoCo refuses the model.
    pub fn new(task: Task) -> Result<Self, LocomotionError> {
        let model = MjModel::from_xml_string(task.mjcf()).map_err(|e| LocomotionError::Model {
            task: task.id(),
            message: format!("{e:?}"),
        })?;
        let dt = model.ffi().opt.timestep * FRAME_SKIP as f64;
        let mut data = MjData::new(Box::new(model));
        data.forward();
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        assert_eq!(init_qpos.len(), task.nq(), "the shipped model's nq");
        Ok(Self {
            task,
            data,
            init_qpos,
            init_qvel,
            dt,
            steps: 0,
            ctrl_f32: vec![0.0; task.nu()],
        })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The environment's time step, `timestep × frame_skip` = 0.008 s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Environment steps since the last reset.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The model's initial qpos (`qpos0`: x = 0, torso height 1.25, all angles 0).
    pub fn init_qpos(&self) -> &[f64] {
        &self.init_qpos
    }

    /// Generalised positions.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Generalised velocities.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Simulation time in seconds.
    pub fn time(&self) -> f64 {
        self.data.ffi().time
    }

    /// The torso height `qpos[1]` (the rootz slide joint has `ref="1.25"` and its body starts
    /// at z = 1.25, so `qpos[1]` is the torso frame's world z; see the tests).
    pub fn torso_height(&self) -> f64 {
        self.qpos()[1]
    }

    /// gymnasium's observation: `qpos[1..] ++ clip(qvel, −10, 10)`.
    pub fn observation(&self) -> Vec<f64> {
        let qpos = self.qpos();
        qpos[1..]
            .iter()
            .copied()
            .chain(
                self.qvel()
                    .iter()
                    .map(|v| v.clamp(-OBS_VELOCITY_CLIP, OBS_VELOCITY_CLIP)),
            )
            .collect()
    }

    /// The world positions `xpos` of every body but the world body, with their names, as of the
    /// last `mj_forward` (a reset or [`LocomotionEnv::set_state`]). After a step they are those
    /// at the start of its last substep, since `mj_step` computes kinematics before integrating.
    pub fn body_positions(&self) -> Vec<(String, [f64; 3])> {
        let model = self.data.model();
        self.data
            .xpos()
            .iter()
            .enumerate()
            .skip(1)
            .map(|(id, p)| {
                let name = model
                    .id_to_name(MjtObjBase::mjOBJ_BODY, id)
                    .unwrap_or("body")
                    .to_string();
                (name, *p)
            })
            .collect()
    }

    /// Capsule segments of the model's geoms (floor excluded) in world coordinates: the two end
    /// points of each capsule's axis and its radius, from `geom_xpos` and `geom_xmat`, as of the
    /// last `mj_forward` (see [`LocomotionEnv::body_positions`]).
    pub fn limb_segments(&self) -> Vec<([f64; 3], [f64; 3], f64)> {
        let model = self.data.model();
        let sizes = model.geom_size();
        let types = model.geom_type();
        self.data
            .geom_xpos()
            .iter()
            .zip(self.data.geom_xmat())
            .enumerate()
            .filter(|(id, _)| types[*id] == MjtGeomBase::mjGEOM_CAPSULE)
            .map(|(id, (p, m))| {
                let half = sizes[id][1];
                // The capsule's axis is the geom frame's z axis, the third column of xmat.
                let axis = [m[2], m[5], m[8]];
                let end = |s: f64| [0, 1, 2].map(|k| p[k] + s * half * axis[k]);
                (end(1.0), end(-1.0), sizes[id][0])
            })
            .collect()
    }

    /// gymnasium's `reset` with a seeded ChaCha8 stream: `mj_resetData`, then `qpos0` and zero
    /// velocity plus independent uniform noise in [−0.005, 0.005) on each of the nq positions,
    /// then each of the nv velocities (gymnasium's draw order), then `mj_forward`. Returns the
    /// observation.
    pub fn reset(&mut self, rng: &mut impl Rng) -> Vec<f64> {
        let qpos = with_noise(&self.init_qpos, rng);
        let qvel = with_noise(&self.init_qvel, rng);
        self.reset_internal(&qpos, &qvel);
        self.observation()
    }

    /// [`LocomotionEnv::reset`] from a fresh `ChaCha8Rng::seed_from_u64(seed)`.
    pub fn reset_seeded(&mut self, seed: u64) -> Vec<f64> {
        self.reset(&mut ChaCha8Rng::seed_from_u64(seed))
    }

    /// Resets to a given state: `mj_resetData`, set qpos/qvel, `mj_forward` (gymnasium's reset
    /// with the noise replaced by the caller's state). Returns the observation.
    ///
    /// # Errors
    /// [`LocomotionError::Shape`] or [`LocomotionError::NonFinite`] for a bad state.
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, LocomotionError> {
        self.check_state(qpos, qvel)?;
        self.reset_internal(qpos, qvel);
        Ok(self.observation())
    }

    /// gymnasium's `set_state`: overwrite qpos/qvel and call `mj_forward`, keeping the rest of
    /// the simulation state (time, the solver's warm start) and the step count.
    ///
    /// # Errors
    /// [`LocomotionError::Shape`] or [`LocomotionError::NonFinite`] for a bad state.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), LocomotionError> {
        self.check_state(qpos, qvel)?;
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        Ok(())
    }

    /// The number of active constraint rows in the current state, contacts and joint limits
    /// (MuJoCo's `nefc`).
    pub fn active_constraints(&self) -> usize {
        usize::try_from(self.data.ffi().nefc).unwrap_or(0)
    }

    /// The action that inverse dynamics assigns to one planned step (the connector ablation's
    /// action source, locomotion specification §8.2): the simulator is reset to
    /// `(qpos, qvel)`, its acceleration set to the finite difference
    /// `(qvel_next − qvel)/dt` over one environment step, `mj_inverse` run, and each actuator's
    /// control read as the generalised force on its joint divided by its gear (Hopper 200,
    /// Walker2d 100). Unclipped: controls outside `[−1, 1]` are what MuJoCo would clamp.
    ///
    /// # Errors
    /// [`LocomotionError::Shape`] or [`LocomotionError::NonFinite`] for a bad state.
    pub fn inverse_dynamics_action(
        &mut self,
        qpos: &[f64],
        qvel: &[f64],
        qvel_next: &[f64],
    ) -> Result<Vec<f64>, LocomotionError> {
        self.check_state(qpos, qvel)?;
        self.check_state(qpos, qvel_next)?;
        self.reset_internal(qpos, qvel);
        let dt = self.dt;
        for ((a, v1), v0) in self.data.qacc_mut().iter_mut().zip(qvel_next).zip(qvel) {
            *a = (v1 - v0) / dt;
        }
        self.data.inverse();
        let model = self.data.model();
        let (trnid, gear, dofadr) = (
            model.actuator_trnid(),
            model.actuator_gear(),
            model.jnt_dofadr(),
        );
        let force = self.data.qfrc_inverse();
        Ok((0..self.task.nu())
            .map(|i| force[dofadr[trnid[i][0] as usize] as usize] / gear[i][0])
            .collect())
    }

    /// The control that carries the simulator from `(qpos, qvel)` to the velocity `qvel_next`
    /// in one environment step, by shooting: [`LocomotionEnv::inverse_dynamics_action`]'s
    /// estimate, clipped to `[−1, 1]`, refined by `iterations` Gauss–Newton steps on the
    /// one-step map `ctrl ↦ qvel(t + dt)` (its Jacobian by forward differences of 10⁻³, the
    /// least-squares step from the normal equations), each clipped to `[−1, 1]`. Unlike the
    /// finite-difference inverse it accounts for the whole step, constraints included. Returns the
    /// control and the RMS velocity miss it leaves.
    ///
    /// # Errors
    /// As [`LocomotionEnv::inverse_dynamics_action`].
    pub fn shooting_action(
        &mut self,
        qpos: &[f64],
        qvel: &[f64],
        qvel_next: &[f64],
        iterations: usize,
    ) -> Result<(Vec<f64>, f64), LocomotionError> {
        let nu = self.task.nu();
        let mut a: Vec<f64> = self
            .inverse_dynamics_action(qpos, qvel, qvel_next)?
            .iter()
            .map(|v| v.clamp(-1.0, 1.0))
            .collect();
        let miss =
            |v: &[f64]| -> Vec<f64> { v.iter().zip(qvel_next).map(|(x, y)| x - y).collect() };
        let mut f = miss(&self.velocity_after(qpos, qvel, &a));
        for _ in 0..iterations {
            let h = 1e-3;
            let mut jac = Vec::with_capacity(nu);
            for j in 0..nu {
                let mut b = a.clone();
                b[j] += h;
                let fj = miss(&self.velocity_after(qpos, qvel, &b));
                jac.push(
                    fj.iter()
                        .zip(&f)
                        .map(|(x, y)| (x - y) / h)
                        .collect::<Vec<f64>>(),
                );
            }
            // Normal equations (JᵀJ) δ = −Jᵀf, nu × nu, row-major.
            let mut m = vec![0.0; nu * nu];
            let mut rhs = vec![0.0; nu];
            for r in 0..nu {
                for c in 0..nu {
                    m[r * nu + c] = jac[r].iter().zip(&jac[c]).map(|(x, y)| x * y).sum();
                }
                rhs[r] = -jac[r].iter().zip(&f).map(|(x, y)| x * y).sum::<f64>();
            }
            let Some(delta) = crate::env::physics::solve_dense(&mut m, &mut rhs) else {
                break;
            };
            for (x, d) in a.iter_mut().zip(&delta) {
                *x = (*x + d).clamp(-1.0, 1.0);
            }
            f = miss(&self.velocity_after(qpos, qvel, &a));
        }
        let rms = (f.iter().map(|v| v * v).sum::<f64>() / f.len() as f64).sqrt();
        Ok((a, rms))
    }

    /// The velocity one environment step after `(qpos, qvel)` under control `ctrl` (f64, from a
    /// fresh reset, so the answer does not depend on earlier calls).
    fn velocity_after(&mut self, qpos: &[f64], qvel: &[f64], ctrl: &[f64]) -> Vec<f64> {
        self.reset_internal(qpos, qvel);
        self.data.ctrl_mut().copy_from_slice(ctrl);
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        self.qvel().to_vec()
    }

    /// One environment step with an f32 action (gymnasium's action space is f32). Actions
    /// outside [−1, 1] are clamped by MuJoCo's `ctrlrange` while the control cost uses them
    /// unclamped, as in gymnasium. Steps after termination or truncation are allowed, as
    /// gymnasium allows them; the outcome keeps reporting the state's health.
    ///
    /// # Errors
    /// [`LocomotionError::Shape`] or [`LocomotionError::NonFinite`] for a bad action.
    pub fn step(&mut self, action: &[f32]) -> Result<StepOutcome, LocomotionError> {
        if action.len() != self.task.nu() {
            return Err(LocomotionError::Shape {
                what: "action",
                task: self.task.id(),
                expected: self.task.nu(),
                got: action.len(),
            });
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(LocomotionError::NonFinite(format!(
                "action component {i} ({})",
                action[i]
            )));
        }
        self.ctrl_f32.copy_from_slice(action);
        Ok(self.step_unchecked())
    }

    /// Moves `ctrl_f32` into MuJoCo and runs one env step; the action is already validated.
    fn step_unchecked(&mut self) -> StepOutcome {
        let x_before = self.qpos()[0];
        for (c, a) in self.data.ctrl_mut().iter_mut().zip(&self.ctrl_f32) {
            *c = f64::from(*a);
        }
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        self.data.rne_post_constraint();
        self.steps += 1;
        let x_velocity = (self.qpos()[0] - x_before) / self.dt;
        let reward = (x_velocity + HEALTHY_REWARD) - f64::from(control_cost(&self.ctrl_f32));
        let unhealthy = self.task.unhealthy(self.qpos(), self.qvel());
        StepOutcome {
            obs: self.observation(),
            reward,
            x_velocity,
            terminated: unhealthy.is_some(),
            truncated: self.steps >= MAX_EPISODE_STEPS,
            unhealthy,
        }
    }

    /// One raw `mj_step` with the current controls, nothing else: the unit of MuJoCo's own speed
    /// (benchmarks).
    pub fn raw_mj_step(&mut self) {
        self.data.step();
    }

    fn reset_internal(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.steps = 0;
    }

    fn check_state(&self, qpos: &[f64], qvel: &[f64]) -> Result<(), LocomotionError> {
        for (what, v) in [("qpos", qpos), ("qvel", qvel)] {
            if v.len() != self.task.nq() {
                return Err(LocomotionError::Shape {
                    what,
                    task: self.task.id(),
                    expected: self.task.nq(),
                    got: v.len(),
                });
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(LocomotionError::NonFinite(format!(
                    "{what} component {i} ({})",
                    v[i]
                )));
            }
        }
        Ok(())
    }
}

/// `base` plus independent uniform noise in [−0.005, 0.005) on each component, in order.
fn with_noise(base: &[f64], rng: &mut impl Rng) -> Vec<f64> {
    base.iter()
        .map(|b| b + rng.random_range(-RESET_NOISE_SCALE..RESET_NOISE_SCALE))
        .collect()
}
