//! `write_atomic` from many threads of one process at once: every write succeeds, the file
//! always holds one writer's whole text, and no temporary file is left behind.

mod common;

use common::scratch;
use experiments::manifest::write_atomic;

#[test]
fn threads_of_one_process_never_collide() {
    // Compared against: the texts written (each writer's is distinct and long enough that a
    // torn or interleaved write could not equal any of them).
    let dir = scratch("atomic-write");
    let path = dir.join("manifest.json");
    let texts: Vec<String> = (0..8)
        .map(|t| format!("{{\"writer\": {t}}}\n").repeat(20_000))
        .collect();
    let all = &texts;
    std::thread::scope(|s| {
        for text in all {
            let path = &path;
            s.spawn(move || {
                for _ in 0..20 {
                    write_atomic(path, text).expect("concurrent write_atomic");
                    let now = std::fs::read_to_string(path).expect("readable");
                    assert!(all.contains(&now), "a reader saw a partial file");
                }
            });
        }
    });
    let last = std::fs::read_to_string(&path).unwrap();
    assert!(texts.contains(&last));
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["manifest.json"], "temporary files left behind");
}

#[cfg(unix)]
#[test]
fn the_file_gets_the_mode_of_a_plain_write() {
    // Compared against: a file made by std::fs::write in the same directory (0666 less the
    // umask), not a temporary file's private 0600.
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("atomic-mode");
    write_atomic(&dir.join("manifest.json"), "{}\n").unwrap();
    std::fs::write(dir.join("plain.json"), "{}\n").unwrap();
    let mode = |n: &str| dir.join(n).metadata().unwrap().permissions().mode() & 0o777;
    assert_eq!(mode("manifest.json"), mode("plain.json"));
}
