//! Paired comparison of two methods on the same episodes: success rates with exact
//! Clopper–Pearson intervals, and the exact two-sided McNemar test on the discordant pairs.
//!
//! Two planners run on one episode set succeed or fail together on most episodes; only the
//! discordant ones (one succeeds, the other fails) carry information about which is better.
//! Under the null hypothesis that both are equally good, each discordant episode favours either
//! with probability ½, so with `g` gained and `l` lost the exact two-sided p-value is
//! `min(1, 2·P(X ≤ min(g, l)))`, `X ~ Binomial(g + l, ½)`.

use serde::Serialize;

use g2sd_monte_carlo::stats::binomial::ln_upper_tail_by_summation;
use g2sd_monte_carlo::stats::{Interval, clopper_pearson};

use super::{EpisodeResult, Outcome};

/// Level of the success-rate intervals (95 %).
pub const SUCCESS_INTERVAL_ALPHA: f64 = 0.05;

/// The exact two-sided McNemar p-value for `gained` and `lost` discordant episodes (1 when
/// there are none).
pub fn mcnemar_exact(gained: u64, lost: u64) -> f64 {
    let n = gained + lost;
    if n == 0 {
        return 1.0;
    }
    // P(X ≤ k) = P(X ≥ n − k) at p = ½, summed term by term from n − k ≥ n/2 (the mean) on:
    // more accurate near ½ than the incomplete beta function, which is off by 1.6e-12 at 9 / 10.
    let k = gained.min(lost);
    (2.0 * ln_upper_tail_by_summation(n - k, n, 0.5).exp()).min(1.0)
}

/// Episodes `b` solves and `a` does not (gained), and the reverse (lost), over outcomes paired
/// by position.
pub fn gained_lost(a: &[Outcome], b: &[Outcome]) -> (u64, u64) {
    let (mut gained, mut lost) = (0u64, 0u64);
    for (x, y) in a.iter().zip(b) {
        let (ok_a, ok_b) = (*x == Outcome::Success, *y == Outcome::Success);
        gained += u64::from(ok_b && !ok_a);
        lost += u64::from(ok_a && !ok_b);
    }
    (gained, lost)
}

/// The 95 % Clopper–Pearson interval of `successes` of `episodes` (`[0, 1]` for none).
pub fn success_interval(successes: u64, episodes: u64) -> Interval {
    clopper_pearson(successes, episodes, SUCCESS_INTERVAL_ALPHA).unwrap_or(Interval {
        low: 0.0,
        high: 1.0,
    })
}

/// Two methods paired by episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedComparison {
    /// The first method (the reference).
    pub a: String,
    /// The second method.
    pub b: String,
    /// Episodes in both runs.
    pub episodes: u64,
    /// Successes of `a`, with their 95 % interval.
    pub a_successes: u64,
    /// The interval of `a`'s success rate.
    pub a_interval: Interval,
    /// Successes of `b`.
    pub b_successes: u64,
    /// The interval of `b`'s success rate.
    pub b_interval: Interval,
    /// Episodes `b` solves and `a` does not.
    pub gained: u64,
    /// Episodes `a` solves and `b` does not.
    pub lost: u64,
    /// The exact two-sided McNemar p-value.
    pub p_value: f64,
}

/// Pairs `a` and `b` (each method's rows of one `eval` run) by episode.
///
/// # Errors
/// A message when the runs are not on the same episodes (count, order, start, goal or seed).
pub fn compare(
    a_name: &str,
    a: &[EpisodeResult],
    b_name: &str,
    b: &[EpisodeResult],
) -> Result<PairedComparison, String> {
    if a.len() != b.len() {
        return Err(format!(
            "{a_name} has {} episodes and {b_name} {}; compare runs of the same `--scene`, \
             `--episodes` and `--seed`",
            a.len(),
            b.len()
        ));
    }
    if a.is_empty() {
        return Err("no episodes to compare".into());
    }
    for (x, y) in a.iter().zip(b) {
        let (ex, ey) = (&x.episode, &y.episode);
        if ex.index != ey.index || ex.seed != ey.seed || ex.start != ey.start || ex.goal != ey.goal
        {
            return Err(format!(
                "episode {} differs between {a_name} and {b_name} (start, goal or seed); compare \
                 runs of the same `--scene`, `--episodes` and `--seed`",
                ex.index
            ));
        }
    }
    let outcomes = |r: &[EpisodeResult]| r.iter().map(|e| e.outcome).collect::<Vec<_>>();
    let (oa, ob) = (outcomes(a), outcomes(b));
    let successes = |o: &[Outcome]| o.iter().filter(|&&x| x == Outcome::Success).count() as u64;
    let (sa, sb) = (successes(&oa), successes(&ob));
    let (gained, lost) = gained_lost(&oa, &ob);
    let n = a.len() as u64;
    Ok(PairedComparison {
        a: a_name.into(),
        b: b_name.into(),
        episodes: n,
        a_successes: sa,
        a_interval: success_interval(sa, n),
        b_successes: sb,
        b_interval: success_interval(sb, n),
        gained,
        lost,
        p_value: mcnemar_exact(gained, lost),
    })
}
