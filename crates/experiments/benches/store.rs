//! Costs of the experiment machinery itself, to compare with episode times: appending a
//! record durably (one write + fsync), reading a results directory back (resume and reports),
//! and expanding a large sweep. `cargo bench -p experiments --bench store`.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, Criterion};
use experiments::record::{EpisodeRecord, Provenance, TimingSummary};
use experiments::store::{read_all, RecordWriter};
use experiments::{Diagnostics, Outcome};

fn record(i: usize) -> EpisodeRecord {
    EpisodeRecord {
        run_id: format!("{i:024x}"),
        experiment: "bench".into(),
        env: "Hopper-v5".into(),
        dataset: "hopper-medium".into(),
        decoder: "pbs".into(),
        decoder_kind: "pbs".into(),
        variant: "pbs[delta=1.0]".into(),
        params: toml::Table::new(),
        swept: BTreeMap::new(),
        seed: i as u64,
        episode_length: 1000,
        runtime: Default::default(),
        raw_return: 1234.5,
        normalized_return: 75.0,
        length: 1000,
        outcome: Outcome::TimeLimit,
        diagnostics: Diagnostics::default(),
        // A full episode's per-step series, as real records carry.
        series: BTreeMap::from([("effective_beam_width".to_string(), vec![17.25; 1000])]),
        replay: None,
        timing: TimingSummary::default(),
        provenance: Provenance {
            commit: "0123456789abcdef".into(),
            versions: BTreeMap::new(),
            config_hash: "h".into(),
            model_hash: "m".into(),
        },
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("experiments-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn bench(c: &mut Criterion) {
    let dir = scratch("append");
    let mut w = RecordWriter::new(&dir, "bench");
    let mut i = 0;
    c.bench_function("append one record (write + fsync)", |b| {
        b.iter(|| {
            i += 1;
            w.append(black_box(&record(i))).unwrap();
        })
    });
    let _ = std::fs::remove_dir_all(&dir);

    let dir = scratch("read");
    let mut w = RecordWriter::new(&dir, "bench");
    for i in 0..1000 {
        w.append(&record(i)).unwrap();
    }
    c.bench_function("read 1000 records (resume)", |b| {
        b.iter(|| black_box(read_all(&dir).unwrap().len()))
    });
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
