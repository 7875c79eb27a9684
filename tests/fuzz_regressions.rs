//! Replays the inputs the fuzzer found failures with (`fuzz/regressions/*.case`)
//! through the fuzz harness (`fuzz/harness.rs`, the code the libFuzzer targets
//! run), so that each bug stays fixed. See `fuzz/README.md`.
//!
//! A `.case` file is a postcard-encoded `harness::Case`: the decoded fuzz input,
//! so this test needs neither libFuzzer nor the `arbitrary` crate.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::{Path, PathBuf};
use std::time::Duration;

/// Generous: a case takes milliseconds; a saved hang is reported after this.
const LIMIT: Duration = Duration::from_secs(10);

fn saved_cases() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz")
        .join("regressions");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "case"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn saved_fuzz_regressions_pass() {
    let files = saved_cases();
    let mut failures = Vec::new();
    for f in &files {
        let name = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let bytes = std::fs::read(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let case: harness::Case =
            postcard::from_bytes(&bytes).unwrap_or_else(|e| panic!("{}: not a saved case: {e}", f.display()));
        if let Err(m) = harness::run_bounded(&case, LIMIT) {
            failures.push(format!("{name}: {m}"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} saved fuzz regressions fail (details in fuzz/regressions/NAME.txt):\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
}

#[test]
fn fuzz_harness_passes_on_ordinary_inputs() {
    for case in harness::baseline_cases() {
        assert_eq!(harness::run(&case), Ok(()), "{case:?}");
    }
}
