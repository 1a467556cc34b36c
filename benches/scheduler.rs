//! The self-trigger decision on the hot path (`TriggerTable::decide`) against
//! the literal Kronecker form of eqs. (24)-(26) (`LiteralKronecker::decide`),
//! for M_max 10 and 50, cl reference, on a fixed pseudo-random error set.
//!
//! `cargo bench --bench scheduler`. The literal form costs milliseconds per
//! decision, so its group takes few samples.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use selftrig_scheduler::{LinearDesign, LiteralKronecker, Reference, Rule, TriggerTable};
use std::hint::black_box;
use std::time::Duration;

/// Fixed error vectors `[e1, e1_dot, ..., e6, e6_dot]` (xorshift64*, fixed
/// seed; the same set `selftrig bench scheduler` uses).
fn xi_set(n: usize) -> Vec<[f64; 12]> {
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut uniform = move || {
        s ^= s >> 12;
        s ^= s << 25;
        s ^= s >> 27;
        let r = s.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (r >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    };
    (0..n)
        .map(|_| {
            // Decaying errors have e_dot about -r e; the trigger fires (m = 1)
            // when the rates lean that way strongly enough, so r varies.
            let r = 1.25 * (uniform() + 1.0);
            let mut xi = [0.0; 12];
            for c in xi.chunks_exact_mut(2) {
                c[0] = 0.02 * uniform();
                c[1] = -r * c[0] + 0.002 * uniform();
            }
            xi
        })
        .collect()
}

fn decide(c: &mut Criterion) {
    let design = LinearDesign::default();
    let xis = xi_set(64);
    for m_max in [10usize, 50] {
        let table = TriggerTable::new(&design, Reference::ClosedLoop, m_max).unwrap();
        let literal = LiteralKronecker::new(&design, Reference::ClosedLoop, m_max).unwrap();

        let mut hot = c.benchmark_group("decide/hot");
        hot.measurement_time(Duration::from_secs(3))
            .warm_up_time(Duration::from_secs(1));
        hot.bench_function(BenchmarkId::from_parameter(format!("m_max={m_max}")), |b| {
            let mut i = 0usize;
            b.iter(|| {
                i = (i + 1) % xis.len();
                table.decide(black_box(&xis[i]), black_box(Rule::First))
            })
        });
        hot.finish();

        let mut lit = c.benchmark_group("decide/literal");
        lit.sample_size(10)
            .measurement_time(Duration::from_secs(4))
            .warm_up_time(Duration::from_millis(500));
        lit.bench_function(BenchmarkId::from_parameter(format!("m_max={m_max}")), |b| {
            let mut i = 0usize;
            b.iter(|| {
                i = (i + 1) % xis.len();
                literal.decide(black_box(&xis[i]), black_box(Rule::First))
            })
        });
        lit.finish();
    }
}

criterion_group!(benches, decide);
criterion_main!(benches);
