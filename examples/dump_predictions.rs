//! Prints, as hex bits, every prediction of every golden fixture case: each
//! agent of each case predicted as the primary (`predict_all`), on 1 and on
//! 2 threads. `benches/same_predictions.sh` builds this at two commits and
//! compares the outputs byte for byte (a refactor must not change one bit).
//!
//! ```text
//! cargo run --release --example dump_predictions -- tests/fixtures > out.txt
//! ```
//!
//! Uses only the engine's public API, so that the same file builds at older
//! commits.

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;
use transmotion::Model;

fn main() {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or("tests/fixtures".into()));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".cases.safetensors"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no case files in {}", dir.display());
    for path in files {
        let f = common::CaseFile::read(&path);
        let model = Model::load(dir.join(f.weights_name())).unwrap();
        let config = model.config().clone();
        for case in f.cases() {
            let scene = f.scene(&case, &config);
            for threads in [1, 2] {
                let mut session = model.session_with_threads(scene.agents(), threads).unwrap();
                let mut out = vec![[0f64; 2]; scene.agents() * config.t_pred];
                let line = match session.predict_all(&scene, &mut out) {
                    Ok(()) => out
                        .iter()
                        .flat_map(|p| p.iter().map(|v| format!("{:016x}", v.to_bits())))
                        .collect::<Vec<_>>()
                        .join(" "),
                    // Cases whose other agents cannot be primaries (no last
                    // position): predict each agent that can.
                    Err(_) => (0..scene.agents())
                        .map(|a| {
                            let mut one = vec![[0f64; 2]; config.t_pred];
                            match session.predict_agent(&scene, a, &mut one) {
                                Ok(()) => one
                                    .iter()
                                    .flat_map(|p| p.iter().map(|v| format!("{:016x}", v.to_bits())))
                                    .collect::<Vec<_>>()
                                    .join(" "),
                                Err(e) => format!("error: {e}"),
                            }
                        })
                        .collect::<Vec<_>>()
                        .join(" | "),
                };
                let file = path.file_name().unwrap().to_string_lossy();
                println!("{file} {} threads={threads} {line}", case.name);
            }
        }
    }
}
