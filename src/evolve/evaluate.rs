//! A generation's fitness evaluations as one parallel map (issue 22; ARCHITECTURE.md
//! "Evolution on a sweep").
//!
//! A cost is a sum over independent runs: the GA's test trajectories, the EP's reaching and
//! tracking runs, and every run of a sweep test set. Mapping over candidates left threads idle
//! whenever the candidates did not divide evenly among them, and on a sweep each candidate is a
//! hundred runs, so a generation ended with one thread finishing the last candidate alone. Here
//! every (candidate, run) pair is one work item, taken one at a time by whichever thread is
//! free; the runs' results are then put together per candidate, in run order, by the same
//! code that computes one candidate's cost on its own thread. Costs are therefore the same
//! bits whatever the thread count, and the same bits as [`PartedCost::cost`].

use super::parallel;
use crate::fuzzy::Engine;

/// A cost made of runs that can go to different threads.
pub trait PartedCost: Sync {
    /// One run's result.
    type Part: Send;
    /// The candidate's cost, put together from its runs.
    type Cost;
    /// Runs per candidate.
    fn part_count(&self) -> usize;
    /// Run `index` (in `0..part_count()`) with `engine` in place.
    fn part(&self, engine: &Engine, index: usize) -> Self::Part;
    /// The cost from every run's result, in run order.
    fn combine(&self, parts: Vec<Self::Part>) -> Self::Cost;

    /// One candidate's cost, on this thread.
    fn cost(&self, engine: &Engine) -> Self::Cost {
        self.combine((0..self.part_count()).map(|i| self.part(engine, i)).collect())
    }
}

/// Every candidate's cost, in candidate order: candidates × runs as one map on `threads`.
pub fn costs<C: PartedCost>(cost: &C, engines: &[Engine], threads: usize) -> Vec<C::Cost> {
    let parts = cost.part_count();
    // Item k is candidate k / parts, run k % parts: candidate-major, so results come back in
    // the order `combine` takes them.
    let items: Vec<usize> = (0..engines.len() * parts).collect();
    let mut results =
        parallel::map(&items, threads, |&k| cost.part(&engines[k / parts], k % parts)).into_iter();
    engines
        .iter()
        .map(|_| cost.combine(results.by_ref().take(parts).collect()))
        .collect()
}
