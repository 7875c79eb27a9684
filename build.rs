//! Extracts the Rust examples of docs/extending.md into `OUT_DIR`
//! (`extending_0.rs`, `extending_1.rs`, ...), where `cfg(test)` modules
//! include them in the places the guide puts them (`src/plant/mod.rs:
//! oscillator`, `src/control/smc.rs`): `cargo test` compiles the guide's code
//! as a reader would paste it. Inner doc comments (`//!`) become plain
//! comments, as `include!` does not take them. Without the guide (a package
//! of the crate alone) nothing is extracted and those tests are left out.

use std::path::Path;

fn main() {
    let guide = Path::new("docs/extending.md");
    println!("cargo:rerun-if-changed={}", guide.display());
    println!("cargo:rustc-check-cfg=cfg(extending_examples)");
    let Ok(text) = std::fs::read_to_string(guide) else {
        return;
    };
    let out = std::env::var("OUT_DIR").expect("cargo sets OUT_DIR");
    let (mut blocks, mut current): (Vec<String>, Option<String>) = (Vec::new(), None);
    for line in text.lines() {
        match (current.as_mut(), line.trim()) {
            (None, "```rust") => current = Some(String::new()),
            (Some(_), "```") => blocks.extend(current.take()),
            (Some(block), _) => {
                block.push_str(&line.replacen("//!", "//", 1));
                block.push('\n');
            }
            (None, _) => {}
        }
    }
    for (i, block) in blocks.iter().enumerate() {
        let path = Path::new(&out).join(format!("extending_{i}.rs"));
        std::fs::write(&path, block).expect("write an extracted example");
    }
    println!("cargo:rustc-cfg=extending_examples");
}
