//! Turns libFuzzer artifacts into saved regressions and replays them.
//!
//! ```text
//! cargo run --example regress -- show   TARGET FILE          # the decoded input
//! cargo run --example regress -- run    TARGET FILE...       # replay raw artifacts
//! cargo run --example regress -- save   TARGET FILE NAME     # -> regressions/NAME.{case,bin,txt}
//! cargo run --example regress -- replay [FILE.case ...]      # default: every regressions/*.case
//! cargo run --example regress -- txt    FILE.case...         # (re)write NAME.txt beside NAME.case
//! cargo run --example regress -- seeds                       # -> corpus/state_bytes/seed-*
//! cargo run --example regress -- time   TARGET DIR           # the slowest inputs of a corpus
//! ```
//!
//! `NAME.case` is the decoded input (postcard-encoded `harness::Case`), what
//! `tests/fuzz_regressions.rs` of the main crate replays; `NAME.bin` is the raw
//! artifact (`cargo fuzz run TARGET regressions/NAME.bin`); `NAME.txt` is the
//! decoded input in words and the failure it produced.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use oasmc_fuzz::harness::{self, Case};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs a case (panics caught, hangs cut off after a minute): `Err(message)` on a failure.
fn replay(case: &Case) -> Result<(), String> {
    harness::run_bounded(case, Duration::from_secs(60))
}

/// The `.txt` description of a saved case.
fn text(target: &str, name: &str, has_bin: bool, case: &Case, outcome: &Result<(), String>) -> String {
    let fuzz = if has_bin {
        format!("RUSTC_BOOTSTRAP=1 cargo fuzz run -s none {target} fuzz/regressions/{name}.bin")
    } else {
        "(none: a hand-made case, not found by the fuzzer)".to_string()
    };
    format!(
        "target: {target}\n\
         replay (repository root): cargo test --test fuzz_regressions\n\
         replay (libFuzzer): {fuzz}\n\
         result: {}\n\ninput:\n{}\n",
        match outcome {
            Ok(()) => "passes".to_string(),
            Err(m) => format!("FAILS: {m}"),
        },
        describe(case)
    )
}

/// The decoded input in words.
fn describe(case: &Case) -> String {
    match case {
        Case::StateBytes(b) => format!("{case:?}\n\n{}", harness::describe_state_bytes(b)),
        _ => format!("{case:#?}"),
    }
}

fn load(target: &str, file: &Path) -> Case {
    let data = std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    oasmc_fuzz::case_for(target, &data)
        .unwrap_or_else(|| panic!("{}: not an input of target {target:?}", file.display()))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    match a.as_slice() {
        ["show", target, file] => {
            println!("{}", describe(&load(target, Path::new(file))));
        }
        ["run", target, files @ ..] => {
            for f in files {
                println!("{f}: {:?}", replay(&load(target, Path::new(f))));
            }
        }
        ["save", target, file, name] => {
            let case = load(target, Path::new(file));
            let dir = root().join("regressions");
            std::fs::create_dir_all(&dir).expect("mkdir regressions");
            let outcome = replay(&case);
            let encoded = postcard::to_stdvec(&case).expect("encode");
            std::fs::write(dir.join(format!("{name}.case")), encoded).expect("write .case");
            let bin = dir.join(format!("{name}.bin"));
            let same = std::fs::canonicalize(file).ok() == std::fs::canonicalize(&bin).ok();
            if !same {
                std::fs::copy(file, &bin).expect("write .bin");
            }
            let text = text(target, &name, true, &case, &outcome);
            std::fs::write(dir.join(format!("{name}.txt")), text).expect("write .txt");
            println!("saved regressions/{name}.{{case,bin,txt}}: {outcome:?}");
        }
        ["txt", files @ ..] => {
            // (Re)writes NAME.txt beside each NAME.case.
            for f in files {
                let f = Path::new(f);
                let case: Case =
                    postcard::from_bytes(&std::fs::read(f).expect("read")).expect("decode .case");
                let target = match &case {
                    Case::Env(_) => "env",
                    Case::Batch(_) => "batch",
                    Case::Controller(_) => "controller",
                    Case::Lqr(_) => "lqr",
                    Case::StateBytes(_) => "state_bytes",
                };
                let name = f.file_stem().expect("name").to_string_lossy().into_owned();
                let bin = f.with_extension("bin");
                let text = text(target, &name, bin.exists(), &case, &replay(&case));
                std::fs::write(f.with_extension("txt"), text).expect("write .txt");
                println!("wrote {}", f.with_extension("txt").display());
            }
        }
        ["replay", files @ ..] => {
            let mut files: Vec<PathBuf> = files.iter().map(PathBuf::from).collect();
            if files.is_empty() {
                files = std::fs::read_dir(root().join("regressions"))
                    .map(|d| {
                        d.filter_map(|e| e.ok().map(|e| e.path()))
                            .filter(|p| p.extension().is_some_and(|x| x == "case"))
                            .collect()
                    })
                    .unwrap_or_default();
                files.sort();
            }
            let mut failed = 0;
            for f in &files {
                let bytes = std::fs::read(f).expect("read");
                let case: Case = postcard::from_bytes(&bytes).expect("decode .case");
                match replay(&case) {
                    Ok(()) => println!("ok    {}", f.display()),
                    Err(m) => {
                        failed += 1;
                        println!("FAIL  {}: {m}", f.display());
                    }
                }
            }
            println!("{} passed, {failed} failed", files.len() - failed);
            if failed > 0 {
                return ExitCode::FAILURE;
            }
        }
        ["time", target, dir] => {
            // The slowest inputs of a corpus (where the fuzzer's time goes).
            let mut t: Vec<(f64, PathBuf)> = std::fs::read_dir(dir)
                .expect("read corpus")
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter_map(|p| {
                    let data = std::fs::read(&p).ok()?;
                    let case = oasmc_fuzz::case_for(target, &data)?;
                    let start = std::time::Instant::now();
                    let _ = std::panic::catch_unwind(|| harness::run(&case));
                    Some((start.elapsed().as_secs_f64(), p))
                })
                .collect();
            t.sort_by(|a, b| b.0.total_cmp(&a.0));
            let total: f64 = t.iter().map(|x| x.0).sum();
            println!("{} inputs, {:.3} s in all", t.len(), total);
            for (s, p) in t.iter().take(10) {
                println!("{:9.3} ms  {}", s * 1e3, p.display());
            }
        }
        ["seeds"] => {
            let dir = root().join("corpus").join("state_bytes");
            std::fs::create_dir_all(&dir).expect("mkdir");
            for (i, s) in harness::state_seeds().iter().enumerate() {
                std::fs::write(dir.join(format!("seed-{i}")), s).expect("write");
            }
            println!("wrote {}", dir.display());
        }
        _ => {
            eprintln!(
                "usage: regress show TARGET FILE | run TARGET FILE... | save TARGET FILE NAME | replay [FILE.case ...] | txt FILE.case... | seeds | time TARGET DIR"
            );
            return ExitCode::from(2);
        }
    }
    ExitCode::SUCCESS
}
