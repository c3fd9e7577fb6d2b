//! One episode's summary of its plans' diagnostics, for any decoder: the effective beam
//! width, the return the model predicted for the executed plan and the best final beam's, the
//! QP solves' statuses and failures, and every metric the decoder reports through
//! [`decoders::Decoder::plan_metrics`] (series `<name>` with one value per plan, and
//! `mean_<name>` over the episode).

use std::collections::BTreeMap;

use decoders::{Decoder, PlanDiagnostics};
use experiments::{Diagnostics, RecordedSolverEvent};

/// A decoder metric's values, and the episode step of each (a plan may not report it).
#[derive(Debug, Default)]
struct Series {
    values: Vec<f64>,
    steps: Vec<f64>,
}

/// Per-episode accumulation of the plans' diagnostics.
#[derive(Debug, Default)]
pub(super) struct EpisodeMetrics {
    plans: u64,
    effective_beam_width: Vec<f64>,
    predicted_return: Vec<f64>,
    best_predicted_return: Vec<f64>,
    decoder: BTreeMap<String, Series>,
    solver: Diagnostics,
    /// The environment's reward at each step (pushed by the episode loop).
    pub(super) reward: Vec<f64>,
}

impl EpisodeMetrics {
    /// Records the plan made at episode step `self.plans`: its effective beam width (distinct
    /// kept sequences, averaged over the planning steps), the return the model predicted for
    /// the executed plan and for the best final beam, solver statuses and failures, and the
    /// decoder's own metrics.
    pub(super) fn add(&mut self, decoder: &dyn Decoder, plan: &PlanDiagnostics) {
        let step = self.plans;
        self.plans += 1;
        let steps = &plan.steps;
        if !steps.is_empty() {
            let sum: usize = steps.iter().map(|s| s.effective_beam_width).sum();
            self.effective_beam_width
                .push(sum as f64 / steps.len() as f64);
        }
        // (JSON has no NaN: a decoder that reports no step leaves these series shorter.)
        if let Some(last) = steps.last() {
            let chosen = last.kept.get(plan.chosen_beam);
            if let Some(r) = chosen.and_then(|&c| last.returns.get(c)) {
                self.predicted_return.push(*r);
            }
            // The gap to the executed plan's estimate is what `select` gave up (zero for TT).
            let best = last
                .kept
                .iter()
                .filter_map(|&c| last.returns.get(c).copied());
            if let Some(r) = best.reduce(f64::max) {
                self.best_predicted_return.push(r);
            }
        }
        for s in steps {
            if let Some(solve) = &s.solve {
                *self.solver.solver_statuses.entry(solve.status).or_default() += 1;
            }
            self.solver
                .solver_events
                .extend(s.solver_events.iter().map(|e| RecordedSolverEvent {
                    step,
                    planning_step: s.step,
                    event: e.clone(),
                }));
        }
        let mut metrics = BTreeMap::new();
        decoder.plan_metrics(plan, &mut metrics);
        for (name, x) in metrics.into_iter().filter(|(_, x)| x.is_finite()) {
            let series = self.decoder.entry(name).or_default();
            series.values.push(x);
            series.steps.push(step as f64);
        }
    }

    /// The record's diagnostics and series. A decoder metric missing from some plans gets a
    /// `<name>_step` series naming the episode step of each value.
    pub(super) fn finish(self) -> (Diagnostics, BTreeMap<String, Vec<f64>>) {
        let mean = |xs: &[f64]| (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64);
        let mut diagnostics = Diagnostics {
            mean_effective_beam_width: mean(&self.effective_beam_width),
            solver_failures: self.solver.solver_events.len() as u64,
            ..self.solver
        };
        let mut series = BTreeMap::new();
        for (name, s) in self.decoder {
            if let Some(m) = mean(&s.values) {
                diagnostics.extra.insert(format!("mean_{name}"), m);
            }
            if s.values.len() as u64 != self.plans {
                series.insert(format!("{name}_step"), s.steps);
            }
            series.insert(name, s.values);
        }
        series.insert(
            "effective_beam_width".to_string(),
            self.effective_beam_width,
        );
        series.insert("predicted_return".to_string(), self.predicted_return);
        series.insert(
            "best_predicted_return".to_string(),
            self.best_predicted_return,
        );
        series.insert("reward".to_string(), self.reward);
        (diagnostics, series)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use decoders::{SolveReport, StepDiagnostics};
    use portfolio::{Recovery, SolveFailure, SolveStatus, SolverEvent};

    /// A decoder stand-in: only its `plan_metrics` (the trait's default) is used.
    fn decoder() -> Box<dyn Decoder> {
        decoders::build_decoder("beam", toml::Table::new()).unwrap()
    }

    fn plan(widths: &[usize], metric: Option<f64>) -> PlanDiagnostics {
        PlanDiagnostics {
            steps: widths
                .iter()
                .map(|&w| {
                    let mut s = StepDiagnostics {
                        effective_beam_width: w,
                        ..StepDiagnostics::default()
                    };
                    if let Some(x) = metric {
                        s.metric("size", x * w as f64);
                    }
                    s
                })
                .collect(),
            ..PlanDiagnostics::default()
        }
    }

    #[test]
    fn metrics_average_over_planning_steps_then_the_episode() {
        // Hand-computed: widths (4 + 2) / 2 = 3; metric 0.5 * (4, 2) -> mean 1.5; then
        // (1, 1) -> 1 and 1; the episode means are 2 and 1.25.
        let d = decoder();
        let mut m = EpisodeMetrics::default();
        m.add(&*d, &plan(&[4, 2], Some(0.5)));
        m.add(&*d, &plan(&[1, 1], Some(1.0)));
        let (diag, series) = m.finish();
        assert_eq!(series["effective_beam_width"], vec![3.0, 1.0]);
        assert_eq!(series["size"], vec![1.5, 1.0]);
        assert!(!series.contains_key("size_step"));
        assert_eq!(diag.mean_effective_beam_width, Some(2.0));
        assert_eq!(diag.extra["mean_size"], 1.25);
    }

    #[test]
    fn a_metric_missing_from_a_plan_names_its_steps() {
        // Hand-written plans: plan 1 reports no metric: the series holds plans 0 and 2, and says so.
        let d = decoder();
        let mut m = EpisodeMetrics::default();
        for metric in [Some(1.0), None, Some(3.0)] {
            m.add(&*d, &plan(&[1], metric));
        }
        let (_, series) = m.finish();
        assert_eq!(series["size"], vec![1.0, 3.0]);
        assert_eq!(series["size_step"], vec![0.0, 2.0]);
    }

    #[test]
    fn predicted_returns_follow_the_chosen_and_the_best_beam() {
        // Final returns (1, 3), the first beam executed: predicted 1, best 3.
        let mut p = plan(&[2], None);
        p.steps[0].returns = vec![1.0, 3.0];
        p.steps[0].kept = vec![0, 1];
        let mut m = EpisodeMetrics::default();
        m.add(&*decoder(), &p);
        let (_, series) = m.finish();
        assert_eq!(series["predicted_return"], vec![1.0]);
        assert_eq!(series["best_predicted_return"], vec![3.0]);
    }

    #[test]
    fn solver_statuses_and_events_are_kept_typed() {
        // Hand-written plan: one accepted solve at step 0, one failure at step 1, counted and
        // kept as given.
        let mut p = plan(&[1, 1], None);
        p.steps[0].solve = Some(SolveReport {
            backend: "osqp".into(),
            status: SolveStatus::Solved,
            iterations: 3,
            solve_time: 0.0,
        });
        p.steps[1].solver_events.push(SolverEvent {
            backend: "native".into(),
            failure: SolveFailure::InvalidWeights,
            recovery: Recovery::Stop,
        });
        p.steps[1].step = 1;
        let mut m = EpisodeMetrics::default();
        m.add(&*decoder(), &p);
        let (diag, _) = m.finish();
        assert_eq!(diag.solver_statuses[&SolveStatus::Solved], 1);
        assert_eq!(diag.solver_failures, 1);
        assert_eq!(diag.solver_events[0].planning_step, 1);
        assert_eq!(
            diag.solver_events[0].event.failure,
            SolveFailure::InvalidWeights
        );
    }
}
