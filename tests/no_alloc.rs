//! Evaluating a rule base, and a whole controller step, must not allocate: the 1 kHz loop
//! cannot afford the allocator's latency or its nondeterministic timing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn evaluation_and_simulation_steps_do_not_allocate() {
    let loaded = mm::scenario::LoadedScenario::default_scenario().unwrap();
    let precomp = &loaded.precompensator_rules.engine;
    let platform = &loaded.platform_rules.engine;
    let mut sim = mm::sim::Simulation::new(&loaded);
    let mut out = [0.0];
    let mut firing = [0.0; 49];
    // Warm up anything lazily initialised (stdout, thread-locals) before counting.
    precomp.eval(&[0.1, 0.2], &mut out);
    sim.step(&mut mm::sim::NoObserver);

    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let mut acc = 0.0;
    for k in 0..1000 {
        let x = (k as f64 / 500.0) - 1.0;
        precomp.eval(&[x, -0.7 * x], &mut out);
        acc += out[0];
        precomp.eval_with_firing(&[0.3 * x, x], &mut out, &mut firing);
        platform.eval(&[0.5 + x, 170.0 * x], &mut out);
        acc += out[0];
    }
    for _ in 0..200 {
        sim.step(&mut mm::sim::NoObserver);
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(acc.is_finite());
    assert_eq!(
        after - before,
        0,
        "{} allocations during evaluation",
        after - before
    );
}
