//! Pieces shared by the theory crate's integration tests.

// Each test file compiles this module and uses only some of its helpers.
#![allow(dead_code)]

use proptest::test_runner::{Config, RngSeed};

/// The seed of every property test's case generator, so that a run of the suite is the same on
/// every machine and CI run. Set `PROPTEST_RNG_SEED` to explore other cases; failures found that
/// way are saved to the `*.proptest-regressions` files beside the tests and replayed first.
const CASE_SEED: u64 = 0x6732_7364;

/// A property-test configuration with `cases` cases from the fixed seed (or from
/// `PROPTEST_RNG_SEED` when it is set).
pub fn property_config(cases: u32) -> Config {
    let mut config = Config::with_cases(cases);
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        config.rng_seed = RngSeed::Fixed(CASE_SEED);
    }
    config
}
