//! decide() must not allocate: counted with a global allocator. Kept in its
//! own test binary with a single test so nothing else allocates meanwhile
//! on this thread (the counter is per thread).

use selftrig_scheduler::oracle::Scheduled;
use selftrig_scheduler::{
    AbsoluteFloor, Adaptive, DecisionInput, DriftRate, LinearDesign, Periodic, Reference, Rule, SelfTriggered,
    TriggerPolicy, TriggerTable,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: ptr came from System.alloc with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

#[test]
fn decide_does_not_allocate() {
    let d = LinearDesign::default();
    let table = TriggerTable::new(&d, Reference::ClosedLoop, 64).unwrap();
    let mut st = SelfTriggered::new(table.clone(), Rule::Literal);
    let mut periodic = Periodic::new(&d, 5).unwrap();
    let mut dyn_policy: Box<dyn TriggerPolicy> = Box::new(SelfTriggered::new(table.clone(), Rule::First));
    let mut drift: Box<dyn TriggerPolicy> = Box::new(DriftRate::new(&d, 25, 0.002, 0.003, 0.02).unwrap());
    let mut adaptive: Box<dyn TriggerPolicy> = Box::new(Adaptive::new(&d, 50, 0.0005, 0.00075).unwrap());
    let mut floor = AbsoluteFloor::new(&d, Reference::Exp { lambda: 3.0 }, 40, Rule::First, 1e-3).unwrap();
    let mut oracle = Scheduled::new(0.002, 2, 10, &[(100.0, 200.0), (400.0, 500.0)]).unwrap();
    let mut checksum = 0u64;
    let before = allocs();
    for n in 0..1000 {
        let xi: [f64; 12] = std::array::from_fn(|j| ((n * 12 + j) as f64).sin());
        let input = DecisionInput {
            t: n as f64,
            xi,
            unmodelled_accel: std::array::from_fn(|j| 0.05 * ((n * 6 + j) as f64).cos()),
        };
        checksum += u64::from(table.decide(&xi, Rule::First).m);
        checksum += u64::from(st.decide(&input).m);
        checksum += u64::from(periodic.decide(&input).m);
        checksum += u64::from(dyn_policy.decide(&input).m);
        checksum += u64::from(drift.decide(&input).m);
        checksum += u64::from(floor.decide(&input).m);
        checksum += u64::from(adaptive.decide(&input).m);
        checksum += u64::from(oracle.decide(&input).m);
    }
    let after = allocs();
    assert_eq!(after - before, 0, "decide allocated");
    assert!(checksum > 0);
    // The counter works: a Vec allocates.
    let v: Vec<u8> = Vec::with_capacity(16);
    assert!(allocs() > after);
    drop(v);
}
