//! Every ADE / FDE in the README's ETH-UCY accuracy table is what
//! `transmotion eval` prints today for the shipped weights: the model's
//! column with `--weights weights/eth-ucy-F.safetensors`, the constant-velocity
//! column with `--baseline cv`, each fold's test scene, to the printed digits
//! (and the average row is the mean of the five). A model retrained without
//! updating the README, or a README edited by hand, fails here.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn data_root() -> PathBuf {
    std::env::var_os("TRANSMOTION_ETH_UCY")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/data/eth-ucy"))
}

/// `(ade, fde)` from a cell such as `**0.805 / 1.602**` or `0.531 / **1.153**`.
fn cell(text: &str) -> (f64, f64) {
    let clean = text.replace("**", "");
    let (a, f) = clean
        .split_once('/')
        .unwrap_or_else(|| panic!("not `ADE / FDE`: {text:?}"));
    (a.trim().parse().unwrap(), f.trim().parse().unwrap())
}

/// One row of the README's accuracy table: the fold, the model's and
/// constant velocity's (ADE, FDE).
struct Row {
    fold: String,
    model: (f64, f64),
    cv: (f64, f64),
}

/// The rows of the README's first accuracy table.
fn readme_table() -> Vec<Row> {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let section = readme
        .split("## Accuracy on ETH-UCY")
        .nth(1)
        .expect("README has an `Accuracy on ETH-UCY` section");
    let mut rows = Vec::new();
    for line in section
        .lines()
        .skip_while(|l| !l.starts_with("| fold |"))
        .skip(2)
    {
        if !line.starts_with('|') {
            break;
        }
        let cols: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        assert!(cols.len() >= 4, "table row {line:?}");
        rows.push(Row {
            fold: cols[0].to_lowercase(),
            model: cell(cols[1]),
            cv: cell(cols[3]),
        });
    }
    assert_eq!(
        rows.len(),
        6,
        "five folds and the average, got {} rows",
        rows.len()
    );
    rows
}

/// `transmotion eval` on one fold's test scene: (ade, fde) as printed.
fn eval(fold: &str, baseline: bool) -> (f64, f64) {
    let weights = root().join(format!("weights/eth-ucy-{fold}.safetensors"));
    let data = data_root().join(fold).join("test");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_transmotion"));
    cmd.args(["eval", "--threads", "2", "--weights"])
        .arg(&weights)
        .arg("--data")
        .arg(&data);
    if baseline {
        cmd.args(["--baseline", "cv"]);
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "eval {fold}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let last = text
        .trim_end()
        .lines()
        .last()
        .unwrap_or_default()
        .to_string();
    let field = |k: &str| -> f64 {
        last.split(' ')
            .find_map(|p| p.strip_prefix(k))
            .unwrap_or_else(|| panic!("no {k} in {last:?}"))
            .parse()
            .unwrap()
    };
    (field("ade="), field("fde="))
}

/// Rounded to the table's three decimals, as the README prints them.
fn printed(x: f64) -> String {
    format!("{x:.3}")
}

#[test]
fn the_readme_accuracy_table_is_what_eval_prints() {
    let rows = readme_table();
    let (mut sum_model, mut sum_cv) = ((0.0, 0.0), (0.0, 0.0));
    let mut failures = Vec::new();
    for Row { fold, model, cv } in &rows[..5] {
        let got = eval(fold, false);
        let got_cv = eval(fold, true);
        for (what, table, run) in [("model", model, got), ("cv", cv, got_cv)] {
            if (printed(table.0), printed(table.1)) != (printed(run.0), printed(run.1)) {
                failures.push(format!(
                    "{fold} {what}: README says {:.3} / {:.3}, eval prints {:.4} / {:.4}",
                    table.0, table.1, run.0, run.1
                ));
            }
        }
        sum_model = (sum_model.0 + got.0, sum_model.1 + got.1);
        sum_cv = (sum_cv.0 + got_cv.0, sum_cv.1 + got_cv.1);
    }
    let (avg_row, avg_model, avg_cv) = (
        &rows[5].model,
        (sum_model.0 / 5.0, sum_model.1 / 5.0),
        (sum_cv.0 / 5.0, sum_cv.1 / 5.0),
    );
    if (printed(avg_row.0), printed(avg_row.1)) != (printed(avg_model.0), printed(avg_model.1)) {
        failures.push(format!(
            "average: README {avg_row:?}, mean of the folds {avg_model:?}"
        ));
    }
    let avg_cv_row = &rows[5].cv;
    if (printed(avg_cv_row.0), printed(avg_cv_row.1)) != (printed(avg_cv.0), printed(avg_cv.1)) {
        failures.push(format!(
            "average cv: README {avg_cv_row:?}, mean of the folds {avg_cv:?}"
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
