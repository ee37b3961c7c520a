//! `g2sd-monte-carlo`: exact Kolmogorov numerics, exact Brownian-bridge samplers, Monte-Carlo
//! estimators with confidence intervals, and the bounds of the G2SD paper, with no ML dependencies.
