//! `--rules-arm` / `--rules-platform`: a controller on another rule base, stepped beside the
//! recorded one on the same recorded inputs (open loop), and the tally of how they differ.

use super::report::Comparison;
use crate::scenario::RuleBase;

/// A controller on another rule base, with its scratch buffers for firing strengths and the
/// per-rule weights of [`Comparison::top_rules`].
pub(super) struct Alternative<C> {
    pub(super) controller: C,
    comparison: Comparison,
    labels: Vec<String>,
    new_firing: Vec<f64>,
    old_firing: Vec<f64>,
    weight: Vec<f64>,
}

impl<C> Alternative<C> {
    pub(super) fn new(
        controller: C,
        comparison: Comparison,
        rules: &RuleBase,
        recorded_rules: usize,
    ) -> Self {
        let n = rules.engine.rule_count();
        Alternative {
            controller,
            comparison,
            labels: rule_labels(rules),
            new_firing: vec![0.0; n],
            old_firing: vec![0.0; recorded_rules],
            weight: vec![0.0; n],
        }
    }

    /// Tallies one step: `diffs` are (field, other − recorded), the first of them the output
    /// the rules are weighted by; `fire(controller, new, old)` fills both rule bases' firing
    /// strengths for this step.
    pub(super) fn add_step(&mut self, diffs: &[(&str, f64)], fire: impl FnOnce(&C, &mut [f64], &mut [f64])) {
        let cmp = &mut self.comparison;
        for &(field, d) in diffs {
            cmp.fields.entry(field.to_string()).or_default().add(d);
        }
        fire(&self.controller, &mut self.new_firing, &mut self.old_firing);
        if fired_set_differs(&self.new_firing, &self.old_firing) {
            cmp.steps_with_different_fired_rules += 1;
        }
        let d = diffs[0].1.abs();
        for (w, f) in self.weight.iter_mut().zip(&self.new_firing) {
            *w += f * d;
        }
        cmp.steps += 1;
    }

    /// The comparison, with the ten rules that contributed most.
    pub(super) fn finish(self) -> Comparison {
        let mut cmp = self.comparison;
        let mut ranked: Vec<(String, f64)> = self
            .labels
            .into_iter()
            .zip(self.weight)
            .filter(|(_, w)| *w > 0.0)
            .collect();
        // Largest first; ties in file order, so the report is deterministic.
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
        ranked.truncate(10);
        cmp.top_rules = ranked;
        cmp
    }
}

/// Rule labels as the file names them, for the report.
fn rule_labels(rules: &RuleBase) -> Vec<String> {
    rules
        .block
        .rule_blocks
        .iter()
        .flat_map(|b| b.rules.iter().map(|r| format!("RULE {}", r.label)))
        .collect()
}

fn fired_set_differs(a: &[f64], b: &[f64]) -> bool {
    a.len() != b.len() || a.iter().zip(b).any(|(x, y)| (*x > 0.0) != (*y > 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fired_sets_compare_by_support_not_strength() {
        assert!(!fired_set_differs(&[0.2, 0.0, 1.0], &[0.9, 0.0, 0.1]));
        assert!(fired_set_differs(&[0.2, 0.0], &[0.2, 0.1]));
        assert!(fired_set_differs(&[0.2], &[0.2, 0.0]));
    }
}
