//! Records files stay under their size limit: a writer begins a new file before one would pass
//! it. Compared against the records as a run wrote them into one file: the split directory
//! must read back to exactly the same records, each file under the limit.

mod common;

use std::path::Path;

use common::{scratch, setup, BASE};
use experiments::store::{read_all, read_file, record_files, RecordWriter};
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{EpisodeRecord, Progress, RunOptions};

/// The 42 records of the synthetic experiment, in one file as its run wrote them.
fn played(name: &str) -> Vec<EpisodeRecord> {
    let dir = scratch(name);
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let s = experiments::run(
        &exp,
        &SyntheticRunner,
        &RunOptions {
            progress: Progress::Hidden,
            ..RunOptions::default()
        },
    )
    .unwrap();
    assert_eq!(s.records_files.len(), 1, "{s:?}");
    read_file(&s.records_files[0]).unwrap()
}

fn line_len(r: &EpisodeRecord) -> u64 {
    serde_json::to_string(r).unwrap().len() as u64 + 1
}

fn size(path: &Path) -> u64 {
    std::fs::metadata(path).unwrap().len()
}

#[test]
fn a_writer_splits_its_records_into_files_under_the_limit() {
    let records = played("rotation-src");
    let longest = records.iter().map(line_len).max().unwrap();
    let limit = 3 * longest;
    let out = scratch("rotation");
    let mut w = RecordWriter::with_limit(&out, "shard-0-of-1", limit);
    for r in &records {
        w.append(r).unwrap();
    }
    let files = record_files(&out).unwrap();
    assert_eq!(files, {
        let mut f = w.files().to_vec();
        f.sort();
        f
    });
    // Three records of at most `longest` bytes fit in each file: at least 42 / 3 files.
    assert!(files.len() >= 14, "{} files", files.len());
    for f in &files {
        assert!(size(f) <= limit, "{}: {} > {limit}", f.display(), size(f));
    }
    assert!(w.files()[1]
        .file_name()
        .unwrap()
        .to_str()
        .unwrap()
        .ends_with("-part2.jsonl"));
    // Read back (file by file, in the order written): the same records in the same order.
    let back: Vec<EpisodeRecord> = w
        .files()
        .iter()
        .flat_map(|f| read_file(f).unwrap())
        .collect();
    assert_eq!(back, records);
    assert_eq!(read_all(&out).unwrap().len(), 42);
}

#[test]
fn a_record_larger_than_the_limit_gets_a_file_of_its_own() {
    let records = played("rotation-big-src");
    let out = scratch("rotation-big");
    let mut w = RecordWriter::with_limit(&out, "shard-0-of-1", 1);
    for r in &records[..3] {
        w.append(r).unwrap();
    }
    assert_eq!(w.files().len(), 3);
    for (f, r) in w.files().iter().zip(&records) {
        assert_eq!(read_file(f).unwrap(), vec![r.clone()]);
    }
}
