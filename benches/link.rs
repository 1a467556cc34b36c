//! The link's per-frame costs (issue 23 sec. 3): bytes per frame of the
//! compact wire (version 2) against version 1's, and the time to encode and
//! sign, and to verify and decode, a sample and a command of the
//! self-trigger's mean hold (7 ticks), with the HMAC-SHA-256 tag alone
//! beside them.
//!
//! `cargo bench --bench link`. The byte counts are printed first (they are
//! exact, not measured); criterion then measures the times on this machine.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use selftrig_runtime::link::auth::LinkKey;
use selftrig_runtime::link::wire::{self, PutAt, MAX_FRAME};
use selftrig_runtime::messages::{Command, Sample};
use std::hint::black_box;

/// Version 1's frame sizes (24 B header, f64 payloads, 4 B CRC; a 60 B
/// schedule frame per activation too).
const V1_SAMPLE: usize = 268;
const V1_COMMAND_FIXED: usize = 24 + 36 + 4;
const V1_FORCE: usize = 48;
const V1_SCHEDULE: usize = 60;

fn sample() -> Sample {
    Sample {
        seq: 1234,
        tick: 5678,
        t: 11.356,
        read_ns: 1_000_000_000,
        sent_ns: 1_000_020_000,
        state: std::array::from_fn(|i| i as f64 * 0.37 - 1.0),
        y_ddot: std::array::from_fn(|i| i as f64 * 0.11),
        applied: std::array::from_fn(|i| 9.81 - i as f64),
        ..Sample::default()
    }
}

fn command(ticks: u32) -> Command {
    let mut c = Command {
        ticks,
        seq: 1234,
        sample_seq: 1234,
        first_tick: 5678,
        sample_read_ns: 1_000_000_000,
        sent_ns: 1_000_200_000,
        ..Command::default()
    };
    for (j, f) in c.forces.iter_mut().enumerate() {
        *f = std::array::from_fn(|i| 14.7 - (j * 6 + i) as f64 * 0.01);
    }
    c
}

fn bench(c: &mut Criterion) {
    let key = LinkKey::from_bytes([0x5a; 32]).session("run", &[1; 16], &[2; 16]);
    let at = PutAt::same_clock(1_000_300_000);
    let mut buf = [0u8; MAX_FRAME];
    let (s, cmd) = (sample(), command(7));
    let ns = wire::encode_sample(&s, at, &key, &mut buf).unwrap();
    let nc = wire::encode_command(&cmd, at, &key, &mut buf).unwrap();
    println!(
        "bytes per frame: sample {ns} (v1 {V1_SAMPLE}), command of 7 ticks {nc} (v1 {}), schedule 0 (v1 {V1_SCHEDULE}); per activation {} (v1 {}), of which tag {} and CRC 4 per frame",
        V1_COMMAND_FIXED + 7 * V1_FORCE,
        ns + nc,
        V1_SAMPLE + V1_COMMAND_FIXED + 7 * V1_FORCE + V1_SCHEDULE,
        selftrig_runtime::link::auth::TAG_LEN
    );
    let mut g = c.benchmark_group("link");
    g.throughput(Throughput::Elements(1));
    g.bench_function("sample: encode + sign", |b| {
        b.iter(|| wire::encode_sample(black_box(&s), at, &key, &mut buf).unwrap())
    });
    let mut sbuf = [0u8; MAX_FRAME];
    let ns = wire::encode_sample(&s, at, &key, &mut sbuf).unwrap();
    g.bench_function("sample: verify + decode", |b| {
        b.iter(|| {
            wire::parse(black_box(&sbuf[..ns]), &key)
                .unwrap()
                .sample(at.local_ns)
                .unwrap()
        })
    });
    g.bench_function("command (7 ticks): encode + sign", |b| {
        b.iter(|| wire::encode_command(black_box(&cmd), at, &key, &mut buf).unwrap())
    });
    let mut cbuf = [0u8; MAX_FRAME];
    let nc = wire::encode_command(&cmd, at, &key, &mut cbuf).unwrap();
    let mut out = Box::<Command>::default();
    g.bench_function("command (7 ticks): verify + decode", |b| {
        b.iter(|| {
            wire::parse(black_box(&cbuf[..nc]), &key)
                .unwrap()
                .command_into(at.local_ns, &mut out)
                .unwrap()
        })
    });
    g.bench_function("tag alone (HMAC-SHA-256, 150 B)", |b| {
        b.iter(|| key.tag(&[black_box(&cbuf[..150])]))
    });
    g.bench_function("CRC-32 alone (150 B)", |b| {
        b.iter(|| crc32fast::hash(black_box(&cbuf[..150])))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
