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

/// A saved `state_bytes` case of an env or a batch holds bytes in the core's
/// postcard layout: they must still decode as the structure (validation may
/// then refuse them; that is what most of them test). A layout change that
/// made them undecodable would let them pass without testing anything.
#[test]
fn saved_state_bytes_cases_match_the_current_layout() {
    use oasmc::batch::BatchEnv;
    use oasmc::episode::Env;
    use oasmc::plant::{CartPole, Pendulum};
    let mut checked = 0;
    for f in saved_cases() {
        let case: harness::Case = postcard::from_bytes(&std::fs::read(&f).expect("read")).expect("a case");
        let harness::Case::StateBytes(data) = case else {
            continue;
        };
        let Some((&sel, rest)) = data.split_first() else {
            continue;
        };
        let ok = match sel % 6 {
            0 => postcard::from_bytes::<Env<Pendulum, 2>>(rest).is_ok(),
            1 => postcard::from_bytes::<Env<CartPole, 4>>(rest).is_ok(),
            2 => postcard::from_bytes::<BatchEnv<Pendulum, 2>>(rest).is_ok(),
            3 => postcard::from_bytes::<BatchEnv<CartPole, 4>>(rest).is_ok(),
            _ => continue, // controllers: see the controller cases' own checks
        };
        assert!(
            ok,
            "{}: no longer decodes in the current layout; rebuild it",
            f.display()
        );
        checked += 1;
    }
    assert!(
        checked >= 5,
        "expected the saved env and batch state_bytes cases, found {checked}"
    );
}

#[test]
fn fuzz_harness_passes_on_ordinary_inputs() {
    for case in harness::baseline_cases() {
        assert_eq!(harness::run(&case), Ok(()), "{case:?}");
    }
}

/// The random sine reaches the harness through `Name::Later` (so that the stored cases'
/// `Name::Known` indices keep their meaning): the names resolve to that disturbance, with the
/// ranges given, and the ordinary batch cases that use it build it.
#[test]
fn random_sines_reach_the_harness_through_later_names() {
    use oasmc::disturbance::DisturbanceSpec;
    use oasmc::plant::CartPole;
    let cfg = harness::random_sine_config(0.1, 0.3, 0.5, 2.0, 0.0, 6.0);
    let built = harness::build_config::<CartPole, 4>(&cfg).unwrap_or_else(|_| panic!("builds"));
    assert_eq!(
        built.disturbance,
        vec![DisturbanceSpec::RandomSine {
            amplitude_low: 0.1,
            amplitude_high: 0.3,
            frequency_low: 0.5,
            frequency_high: 2.0,
            phase_low: 0.0,
            phase_high: 6.0,
        }]
    );
    let with_sines = harness::baseline_cases()
        .iter()
        .filter(|c| match c {
            harness::Case::Batch(b) => b.envs.iter().any(|e| {
                harness::build_config::<CartPole, 4>(&e.cfg)
                    .is_ok_and(|c| c.disturbance.iter().any(|d| d.kind() == "random_sine"))
            }),
            _ => false,
        })
        .count();
    assert!(
        with_sines >= 3,
        "{with_sines} ordinary batch cases with random sines"
    );
}
