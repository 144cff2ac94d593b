//! End to end as a user converts: an original-format checkpoint (`.pth.tar`
//! from the original training scripts' layout, embedding rows not yet
//! renormalised) -> `converter/export.py` -> engine, against the predictions
//! the reference computed from the checkpoint itself.

mod common;

use common::*;
use std::path::PathBuf;
use std::process::Command;
use transmotion::Model;

/// The project's Python (`.venv`, made by converter/setup_venv.sh), or `$TRANSMOTION_PYTHON`.
fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TRANSMOTION_PYTHON") {
        return p.into();
    }
    let venv = root().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "{} is missing: run `bash converter/setup_venv.sh` first",
        venv.display()
    );
    venv
}

#[test]
fn original_checkpoints_convert_and_match_the_reference() {
    let out_dir = std::env::temp_dir().join(format!("transmotion-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    let mut checked = 0;
    for cases_path in case_files(|name| name.contains("-orig.")) {
        let f = CaseFile::read(&cases_path);
        let stem = cases_path
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .trim_end_matches(".cases.safetensors")
            .to_string();
        let checkpoint = fixtures_dir().join(format!("{stem}.pth.tar"));
        let converted = out_dir.join(format!("{stem}.safetensors"));
        let status = Command::new(python())
            .arg(root().join("converter/export.py"))
            .arg(&checkpoint)
            .arg(&converted)
            .status()
            .expect("run converter/export.py");
        assert!(
            status.success(),
            "export.py failed on {}",
            checkpoint.display()
        );
        let model = Model::load(&converted).unwrap();
        let config = model.config().clone();
        assert_eq!(config.source, "original", "{stem}: metadata source");
        let cases = f.cases();
        let mut session = model
            .session(cases.iter().map(|c| c.agents).max().unwrap())
            .unwrap();
        let mut future = vec![[0f64; 2]; config.t_pred];
        for case in &cases {
            let scene = f.scene(case, &config);
            session.predict(&scene, &mut future).unwrap();
            let name = format!("{}.prediction", case.name);
            compare(
                &format!("{stem}: {name}"),
                &flatten(&future),
                &f.expect(&name).1,
                PREDICTION_M,
            )
            .unwrap();
            checked += 1;
        }
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    assert!(checked > 0);
}
