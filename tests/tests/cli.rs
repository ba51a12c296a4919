//! The `dmloc` command as a user runs it: config checks and the grid benchmark.

use dmloc_tests::dmloc;

#[test]
fn shipped_configs_pass_the_check() {
    let (ok, out, err) = dmloc(&["config", "check", "config/default.toml"]);
    assert!(ok, "{err}");
    assert!(
        out.contains("ok") && out.contains("36 × 160 × 160"),
        "{out}"
    );
    let (ok, out, err) = dmloc(&["config", "check", "config/paper.toml", "--print"]);
    assert!(ok, "{err}");
    assert!(
        out.contains("72 × 256 × 256") && out.contains("kernel = ["),
        "{out}"
    );
}

#[test]
fn bad_configs_name_the_file_and_key() {
    for (file, key) in [
        ("tests/fixtures/bad_theta.toml", "map.theta_bins"),
        ("tests/fixtures/bad_kernel.toml", "motion.kernel"),
        ("tests/fixtures/unknown_key.toml", "cell_size"),
        ("tests/fixtures/over_budget.toml", "memory_budget_mib"),
    ] {
        let (ok, _, err) = dmloc(&["config", "check", file]);
        assert!(!ok, "{file} was accepted");
        assert!(err.contains(file) && err.contains(key), "{file}: {err}");
    }
    let (ok, _, err) = dmloc(&["config", "check", "tests/fixtures/no_such_file.toml"]);
    assert!(!ok && err.contains("no_such_file.toml"), "{err}");
}

#[test]
fn grid_bench_reports_every_row_as_json() {
    let (ok, out, err) = dmloc(&[
        "bench",
        "grid",
        "--config",
        "tests/fixtures/tiny.toml",
        "--backend",
        "cpu",
        "--iters",
        "3",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&out).expect("bench --json prints one JSON object");
    let names: Vec<&str> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["predict (separable)", "correct", "extract", "full cycle"]
    );
    for r in v["rows"].as_array().unwrap() {
        assert!(r["median_ms"].as_f64().unwrap() > 0.0);
    }
    let d = &v["dense_vs_separable"];
    assert!(d["ratio"].as_f64().unwrap() > 1.0, "{d}");
    assert!(d["max_abs_diff"].as_f64().unwrap() < 1e-4, "{d}");
    assert!(v["memory"]["copy_gb_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["volume"], serde_json::json!([8, 24, 32]));
}

#[test]
fn wgpu_backend_request_is_a_clear_error_until_it_exists() {
    let (ok, _, err) = dmloc(&[
        "bench",
        "grid",
        "--config",
        "tests/fixtures/tiny.toml",
        "--backend",
        "wgpu",
    ]);
    assert!(!ok);
    assert!(err.contains("wgpu"), "{err}");
}
