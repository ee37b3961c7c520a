//! Exponential moving average of the weights, as Diffuser's trainer keeps it: every `every`
//! optimiser steps, the average is reset to a copy of the weights while `step < start`, and
//! afterwards updated as `ema ← decay·ema + (1 − decay)·weights`. Diffuser: decay 0.995, every 10
//! steps, start 2000; planning uses the averaged weights.

use super::NnError;

/// The averaged weights and their update rule.
#[derive(Clone, Debug)]
pub struct Ema {
    /// Decay per update.
    pub decay: f64,
    /// Update period in optimiser steps.
    pub every: usize,
    /// Step before which the average is a copy.
    pub start: usize,
    values: Vec<Vec<f32>>,
}

impl Ema {
    /// An average initialised to `weights`.
    pub fn new(decay: f64, every: usize, start: usize, weights: &[Vec<f32>]) -> Self {
        Self {
            decay,
            every,
            start,
            values: weights.to_vec(),
        }
    }

    /// Applies the rule after the optimiser step numbered `step` (0-based, counted before the
    /// increment, as in the original trainer).
    ///
    /// # Errors
    /// [`NnError::Shape`] if `weights` does not match the averaged parameter list.
    pub fn after_step(&mut self, step: usize, weights: &[Vec<f32>]) -> Result<(), NnError> {
        let same = weights.len() == self.values.len()
            && weights
                .iter()
                .zip(&self.values)
                .all(|(w, e)| w.len() == e.len());
        if !same {
            return Err(NnError::Shape {
                op: "EMA",
                problem: "weights do not match the averaged parameter list".into(),
            });
        }
        if self.every == 0 || step % self.every != 0 {
            return Ok(());
        }
        if step < self.start {
            self.values = weights.to_vec();
            return Ok(());
        }
        let keep = self.decay as f32;
        let take = (1.0 - self.decay) as f32;
        for (e, w) in self.values.iter_mut().zip(weights) {
            for (a, &b) in e.iter_mut().zip(w) {
                *a = *a * keep + take * b;
            }
        }
        Ok(())
    }

    /// The averaged weights, flat, in parameter order.
    pub fn values(&self) -> &[Vec<f32>] {
        &self.values
    }
}
