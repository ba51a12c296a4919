//! `dmloc eval` as a user runs it on TUM files: JSON numbers, the plot, clear errors.

use dmloc_tests::dmloc;
use std::path::PathBuf;

const GT: &str = "shared/eval/tests/fixtures/gt.tum";
const EST: &str = "shared/eval/tests/fixtures/est.tum";

/// A unique scratch directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir = std::env::temp_dir().join(format!(
            "dmloc-eval-cli-{tag}-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn close(v: &serde_json::Value, expected: f64) -> bool {
    v.as_f64().is_some_and(|x| (x - expected).abs() < 1e-6)
}

#[test]
fn json_has_the_numbers_evo_prints_and_plot_writes_a_png() {
    let dir = TempDir::new("json");
    let plot = dir.0.join("traj.png");
    let plot_arg = plot.to_str().unwrap();
    let (ok, out, err) = dmloc(&[
        "eval", "--gt", GT, "--est", EST, "--align", "se3", "--plot", plot_arg, "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&out).expect("eval --json prints one JSON object");
    assert_eq!(v["matched"], 216);
    assert_eq!(v["gt_poses"], 230);
    assert_eq!(v["est_poses"], 221);
    // evo_ape tum gt.tum est.tum -a (see shared/eval/tests/fixtures/evo_reference.txt).
    let ape = &v["ape_m"];
    assert_eq!(ape["count"], 216);
    assert!(close(&ape["rmse"], 0.3350116765914021), "{ape}");
    assert!(close(&ape["mean"], 0.3055536594136662), "{ape}");
    assert!(close(&ape["median"], 0.3269488432168307), "{ape}");
    assert!(close(&ape["std"], 0.13736733480525648), "{ape}");
    assert!(close(&ape["max"], 0.6253678893449159), "{ape}");
    // evo_rpe tum gt.tum est.tum (RPE without scale does not depend on the alignment).
    assert!(
        close(&v["rpe_m"]["rmse"], 0.11802840585798363),
        "{}",
        v["rpe_m"]
    );
    assert_eq!(v["rpe_m"]["count"], 215);
    assert!(v["heading_deg"]["max"].as_f64().unwrap() > 0.0);
    assert!(close(&v["alignment"]["scale"], 1.0));
    assert_eq!(v["options"]["alignment"], "se3");

    let png = std::fs::read(&plot).expect("--plot writes the file");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let dims = (
        u32::from_be_bytes(png[16..20].try_into().unwrap()),
        u32::from_be_bytes(png[20..24].try_into().unwrap()),
    );
    assert_eq!(dims, (1000, 800));
}

#[test]
fn table_lists_every_statistic() {
    let (ok, out, err) = dmloc(&[
        "eval",
        "--gt",
        GT,
        "--est",
        EST,
        "--align",
        "se2",
        "--rpe-delta",
        "10",
    ]);
    assert!(ok, "{err}");
    for row in [
        "max",
        "mean",
        "median",
        "min",
        "rmse",
        "sse",
        "std",
        "count",
        "APE (m)",
        "heading",
        "RPE (m, Δ 10 f)",
    ] {
        assert!(out.contains(row), "no {row:?} in\n{out}");
    }
    // evo_ape tum gt.tum est_planar.tum -a: rmse 0.3335882573010533.
    assert!(out.contains("0.333588"), "{out}");
}

#[test]
fn bad_inputs_name_the_file() {
    let dir = TempDir::new("bad");
    let bad = dir.0.join("bad.tum");
    std::fs::write(
        &bad,
        "# stamp x y z qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n",
    )
    .unwrap();
    let bad_arg = bad.to_str().unwrap();
    let (ok, _, err) = dmloc(&["eval", "--gt", GT, "--est", bad_arg]);
    assert!(!ok);
    assert!(
        err.contains(&format!("{bad_arg}:3:")) && err.contains("expected 8 values"),
        "{err}"
    );

    let (ok, _, err) = dmloc(&["eval", "--gt", "no_such_gt.tum", "--est", EST]);
    assert!(!ok && err.contains("no_such_gt.tum"), "{err}");

    // Nothing within 1 µs: the jittered estimate matches no ground-truth stamp.
    let (ok, _, err) = dmloc(&["eval", "--gt", GT, "--est", EST, "--max-diff-s", "0.000001"]);
    assert!(!ok && err.contains("no matching stamps"), "{err}");
}
