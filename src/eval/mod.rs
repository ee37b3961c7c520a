//! The evaluation protocol: episodes, the tracking rollout, outcomes and metrics, identical for
//! every planner.
//!
//! - **Episodes**: start and goal positions drawn from free cells plus noise, at least
//!   [`CLEARANCE`] from every wall (beyond the ball's radius) and with a safety margin of at least
//!   [`CLEARANCE`]; stratified over four bands of grid distance between start and goal cells so
//!   short and long queries are equally represented. The start is at rest. The same seed gives the
//!   same episodes for every method, and the episode set is saved with the results.
//! - **Rollout**: one open-loop plan per episode, tracked by Diffuser's controller (baselines spec
//!   §2.4): at step `t` the waypoint is `plan[t + 1]`, or the last state with zero velocity once
//!   the plan is exhausted; the action is `(w_pos − s_pos) + (w_vel − s_vel)`, clipped by the
//!   environment. At most 800 steps.
//! - **Outcome**: `success` when the ball comes within the scene's goal radius of the goal with no
//!   wall contact and no state of negative margin before; otherwise the first failure in time:
//!   `fail_wall` (a step with a wall contact), `fail_obst` (a state with negative margin; a step's
//!   contact is checked before its resulting state), `fail_time`. `no_route` when the planner
//!   reports that no safe route exists.
//! - **Feasibility**: whether an episode can be solved at all, from the scene's geometry alone
//!   ([`FreeSpace`]): an unsafe set can cut a pocket out of the maze, and an episode from inside
//!   it to outside has no collision-free, safe path.

pub mod benchmark;
mod episodes;
pub mod loco_ablations;
pub mod paired;
mod paper;
pub mod results_file;
mod rollout;
pub mod shards;
pub mod table;
pub mod table2;

pub use crate::env::{FEASIBILITY_STEP, FreeSpace};
pub use benchmark::{
    CertificateTally, EpisodeError, Feasibility, MethodResults, for_each_plan, run_episodes,
};
pub use episodes::{CLEARANCE, Episode, make_episodes};
pub use paired::{PairedComparison, compare, gained_lost, mcnemar_exact, success_interval};
pub use paper::{
    PAPER_BETA_ABLATION, PAPER_CONNECTOR_ABLATION, PAPER_TABLE1, PAPER_TABLE2, PAPER_TABLE3,
    PaperAblationRow, PaperLocoRow, PaperRow, PaperUsageRow, format_spec, paper_row,
    paper_table2_row, paper_usage_row, same_weight,
};
pub use rollout::{
    EpisodeResult, GeometrySummary, Outcome, PlanGeometry, Summary, no_route_result, rollout,
    summarize, tracking_action,
};
pub use table::{feasibility_note, table_row, table1_markdown};
