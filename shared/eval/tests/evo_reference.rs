//! The numbers evo_ape / evo_rpe print for the fixture pair, reproduced to 1e-6.
//!
//! `fixtures/evo_reference.txt` is evo's output for `fixtures/{gt,est,est_planar}.tum`
//! (made by `fixtures/make_fixture.py`, numbers extracted by `fixtures/evo_reference.sh`;
//! both scripts say how). The planar (SE(2)) numbers are evo's `-a` on `est_planar.tum`,
//! the estimate dropped onto the ground plane: for planar poses a 3D Umeyama fit is the
//! planar one. Heading numbers are evo's `-r angle_deg` on the same planar file, where
//! the rotation angle of the error is exactly the heading error.

use dmloc_eval::{Alignment, ErrorStats, EvalOptions, evaluate, read_tum};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// name → (count, stats) from the committed evo output.
fn reference() -> HashMap<String, (usize, HashMap<String, f64>)> {
    let text = std::fs::read_to_string(fixture("evo_reference.txt")).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let mut it = l.split_whitespace();
            let name = it.next().unwrap().to_string();
            let count: usize = it.next().unwrap().parse().unwrap();
            let stats = it
                .map(|kv| {
                    let (k, v) = kv.split_once('=').unwrap();
                    (k.to_string(), v.parse::<f64>().unwrap())
                })
                .collect();
            (name, (count, stats))
        })
        .collect()
}

fn check(what: &str, got: &ErrorStats, expected: &(usize, HashMap<String, f64>)) {
    assert_eq!(got.count, expected.0, "{what}: count");
    let fields = [
        ("max", got.max),
        ("mean", got.mean),
        ("median", got.median),
        ("min", got.min),
        ("rmse", got.rmse),
        ("sse", got.sse),
        ("std", got.std),
    ];
    for (k, v) in fields {
        let e = expected.1[k];
        // sse sums ~200 squares: compare it relative to its size.
        let tol = if k == "sse" { 1e-6 * e.max(1.0) } else { 1e-6 };
        assert!((v - e).abs() <= tol, "{what}: {k} = {v}, evo says {e}");
    }
}

#[test]
fn ape_rpe_and_heading_match_evo() {
    let gt = read_tum(fixture("gt.tum")).unwrap();
    let est = read_tum(fixture("est.tum")).unwrap();
    let reference = reference();
    let opts = |alignment, correct_scale| EvalOptions {
        alignment,
        correct_scale,
        ..EvalOptions::default()
    };
    use Alignment::{None as Unaligned, Se2, Se3};
    let cases: [(&str, EvalOptions); 8] = [
        ("none", opts(Unaligned, false)),
        ("se3", opts(Se3, false)),
        ("sim3", opts(Se3, true)),
        ("scale", opts(Unaligned, true)),
        ("se2", opts(Se2, false)),
        ("se2_scale", opts(Se2, true)),
        (
            "max_diff_2ms",
            EvalOptions {
                max_diff_s: 0.002,
                ..EvalOptions::default()
            },
        ),
        (
            "d10",
            EvalOptions {
                rpe_delta: 10,
                ..EvalOptions::default()
            },
        ),
    ];
    let mut checked = 0;
    for (name, o) in cases {
        let ev = evaluate(&gt, &est, &o).unwrap();
        let rpe = ev.rpe.as_ref().unwrap();
        for (kind, stats) in [("ape", &ev.ape), ("heading", &ev.heading), ("rpe", rpe)] {
            let key = format!("{kind}_{name}");
            if let Some(expected) = reference.get(&key) {
                check(&key, stats, expected);
                checked += 1;
            }
        }
        if name == "none" {
            check("rpe_d1", rpe, &reference["rpe_d1"]);
            checked += 1;
        }
    }
    let all = EvalOptions {
        rpe_delta: 10,
        rpe_all_pairs: true,
        ..EvalOptions::default()
    };
    let ev = evaluate(&gt, &est, &all).unwrap();
    check(
        "rpe_d10_all",
        ev.rpe.as_ref().unwrap(),
        &reference["rpe_d10_all"],
    );
    checked += 1;
    assert_eq!(checked, reference.len(), "every reference line is checked");
}

#[test]
fn the_planar_file_gives_the_same_se2_numbers() {
    // Projecting in memory and projecting in the file are the same thing.
    let gt = read_tum(fixture("gt.tum")).unwrap();
    let est = read_tum(fixture("est.tum")).unwrap();
    let planar = read_tum(fixture("est_planar.tum")).unwrap();
    let o = EvalOptions {
        alignment: Alignment::Se2,
        ..EvalOptions::default()
    };
    let a = evaluate(&gt, &est, &o).unwrap();
    let b = evaluate(&gt, &planar, &o).unwrap();
    assert!((a.ape.rmse - b.ape.rmse).abs() < 1e-12);
    assert!((a.heading.rmse - b.heading.rmse).abs() < 1e-9);
}
