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
    let (ok, out, err) = dmloc(&["config", "check", "config/default.toml", "--print"]);
    assert!(ok, "{err}");
    assert!(
        out.contains("36 × 160 × 160") && out.contains("kernel = ["),
        "{out}"
    );
    // The paper's sizes over the shipped model's map.
    let (ok, out, err) = dmloc(&["config", "check", "config/paper.toml"]);
    assert!(ok, "{err}");
    assert!(out.contains("72 × 256 × 256"), "{out}");
}

/// `config check` runs the supervisor's preflight: a model card for another map, a
/// replay dataset that is not there and missing service binaries fail it, naming the
/// file, as `dmloc run` would before starting anything.
#[test]
fn config_check_runs_the_supervisors_preflight() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let root = dmloc_tests::workspace_root();
    for f in ["heatmap.safetensors", "heatmap.card.json"] {
        std::fs::copy(root.join("models").join(f), d.join(f)).unwrap();
    }
    let model = d.join("heatmap.safetensors");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        format!("[model]\npath = {:?}\n", model.display().to_string()),
    )
    .unwrap();
    let check = || dmloc(&["config", "check", cfg.to_str().unwrap()]);
    let (ok, out, err) = check();
    assert!(ok && out.contains("ok"), "{err}");
    // The card names a map of 40 m × 40 m; the config's is 80 m × 80 m.
    let card_path = d.join("heatmap.card.json");
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&card_path).unwrap()).unwrap();
    card["map"]["extent_m"] = serde_json::json!([40.0, 40.0]);
    std::fs::write(&card_path, card.to_string()).unwrap();
    let (ok, _, err) = check();
    assert!(!ok, "a card for another map passed");
    assert!(
        err.contains(&card_path.display().to_string()) && err.contains("model mismatch"),
        "{err}"
    );
    assert_eq!(err.matches("model mismatch").count(), 1, "said once: {err}");
    // A replay source whose dataset is not there.
    std::fs::copy(root.join("models/heatmap.card.json"), &card_path).unwrap();
    let ds = d.join("no_dataset");
    std::fs::write(
        &cfg,
        format!(
            "[model]\npath = {:?}\n[source]\nkind = \"replay\"\ndataset = {:?}\n",
            model.display().to_string(),
            ds.display().to_string()
        ),
    )
    .unwrap();
    let (ok, _, err) = check();
    assert!(!ok && err.contains("no_dataset/frames.csv"), "{err}");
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

/// `dmloc bench grid` on the tiny config, CPU, three repetitions, JSON; `extra` added.
fn tiny_grid_bench(extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "bench",
        "grid",
        "--config",
        "tests/fixtures/tiny.toml",
        "--backend",
        "cpu",
        "--iters",
        "3",
        "--json",
    ];
    args.extend_from_slice(extra);
    let (ok, out, err) = dmloc(&args);
    assert!(ok, "{err}");
    bench_rows(&out)
}

/// `dmloc bench render` renders the multi-storey car park too (a measurement, no limit).
#[test]
fn render_bench_runs_on_storeys() {
    let (ok, out, err) = dmloc(&[
        "bench", "render", "--frames", "20", "--floors", "3", "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["floors"], 3, "{v}");
    assert_eq!(v["frames"], 20, "{v}");
    assert!(v["frames_per_s_one_core"].as_f64().unwrap() > 0.0, "{v}");
    let (ok, _, err) = dmloc(&["bench", "render", "--floors", "0"]);
    assert!(!ok && err.contains("--floors"), "{err}");
}

#[test]
fn grid_bench_reports_every_row_as_json() {
    let v = tiny_grid_bench(&[]);
    let d = &v["dense_vs_separable"];
    // The ratio is a measurement (the README reports it), not a claim a test can make.
    let ratio = d["ratio"].as_f64().unwrap();
    assert!(ratio.is_finite() && ratio > 0.0, "{d}");
    assert!(d["max_abs_diff"].as_f64().unwrap() < 1e-4, "{d}");
    assert!(v["memory"]["copy_gb_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["volume"], serde_json::json!([8, 24, 32]));
    assert_eq!(
        v["floors"],
        serde_json::json!([]),
        "no --floors: no floor rows"
    );
}

#[test]
fn grid_bench_times_the_cycle_per_floor() {
    let v = tiny_grid_bench(&["--floors", "3"]);
    let floors: Vec<(u64, u64)> = v["floors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["floors"].as_u64().unwrap(), f["ramps"].as_u64().unwrap()))
        .collect();
    assert_eq!(floors, [(1, 0), (2, 1), (3, 2)]);
    for f in v["floors"].as_array().unwrap() {
        assert!(f["cycle_median_ms"].as_f64().unwrap() > 0.0, "{f}");
    }
    let (ok, _, err) = dmloc(&["bench", "grid", "--floors", "0"]);
    assert!(!ok && err.contains("--floors"), "{err}");
}

fn bench_rows(out: &str) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(out).expect("bench --json prints one JSON object");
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
    assert!(v["pose_read_at_correct"].is_boolean(), "{v}");
    v
}

/// `--backend wgpu` runs wherever any wgpu adapter exists (lavapipe in CI) and reports it;
/// without one the command fails with the message that says what to install, and so does
/// this test unless `DMLOC_SKIP_GPU_TESTS=1`.
#[test]
fn wgpu_backend_runs_or_names_the_missing_driver() {
    let (ok, out, err) = dmloc(&[
        "bench",
        "grid",
        "--config",
        "tests/fixtures/tiny.toml",
        "--backend",
        "wgpu",
        "--iters",
        "2",
        "--json",
    ]);
    if ok {
        let v = bench_rows(&out);
        assert_eq!(v["backend"], "wgpu");
        let name = v["adapter"]["name"].as_str().unwrap_or_default();
        assert!(!name.is_empty(), "{}", v["adapter"]);
        assert!(v["adapter"]["device_type"].is_string(), "{}", v["adapter"]);
        assert_eq!(v["volume"], serde_json::json!([8, 24, 32]));
    } else {
        assert!(
            err.contains("no wgpu adapter found") && err.contains("mesa-vulkan-drivers"),
            "{err}"
        );
        let skip = std::env::var("DMLOC_SKIP_GPU_TESTS").is_ok_and(|v| v == "1");
        assert!(
            skip,
            "no wgpu adapter (set DMLOC_SKIP_GPU_TESTS=1 to skip): {err}"
        );
        eprintln!("SKIPPED (DMLOC_SKIP_GPU_TESTS=1): no wgpu adapter");
    }
}

/// `--backend auto` takes wgpu only on a real GPU and says which backend it measured.
#[test]
fn auto_backend_reports_its_choice() {
    let (ok, out, err) = dmloc(&[
        "bench",
        "grid",
        "--config",
        "tests/fixtures/tiny.toml",
        "--backend",
        "auto",
        "--iters",
        "2",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v = bench_rows(&out);
    assert!(err.contains("backend auto:"), "{err}");
    match v["backend"].as_str() {
        Some("cpu") => assert!(v["adapter"].is_null()),
        Some("wgpu") => {
            let t = v["adapter"]["device_type"].as_str().unwrap_or_default();
            assert!(t.ends_with("GPU") && t != "virtual GPU", "{t}");
        }
        other => panic!("backend {other:?}"),
    }
}

#[test]
fn simulate_writes_the_default_set_and_its_pictures() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_str().unwrap();
    let (ok, stdout, err) = dmloc(&["simulate", "--out", dir, "--frames", "4"]);
    assert!(ok, "{err}");
    for t in 1..=3 {
        let d = out.path().join(format!("traj{t}"));
        for f in [
            "frames.csv",
            "groundtruth.tum",
            "odometry.tum",
            "map.toml",
            "world.toml",
            "frames/000003.png",
        ] {
            assert!(d.join(f).is_file(), "traj{t}/{f} missing");
        }
        assert!(stdout.contains(&format!("traj{t}: 4 frames")), "{stdout}");
    }
    // The validation sets beside them, the drive of its own among them.
    for v in ["val", "valview", "valdrive"] {
        assert!(
            out.path().join(v).join("frames.csv").is_file(),
            "{v} missing"
        );
        assert!(stdout.contains(&format!("{v}: 4 frames")), "{stdout}");
    }
    for p in ["overview.png", "contact_sheet.png"] {
        let img = image::open(out.path().join(p)).unwrap();
        assert!(img.width() > 100 && img.height() > 100);
    }
    // The raw odometry evaluates against the ground truth.
    let gt = out.path().join("traj2/groundtruth.tum");
    let od = out.path().join("traj2/odometry.tum");
    let (ok, json, err) = dmloc(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        od.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let odometry_rmse = v["ape_m"]["rmse"].as_f64().unwrap();
    // Four frames of noisy odometry: off, but by centimetres to metres, not more.
    assert!(odometry_rmse > 1e-4 && odometry_rmse < 5.0, "{v}");
    // The ground truth against itself is exact.
    let (ok, json, err) = dmloc(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        gt.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(v["ape_m"]["rmse"].as_f64().unwrap() < 1e-9, "{v}");
}

/// The helpers run exactly the binaries cargo built for these tests.
#[test]
fn the_binaries_run_are_the_ones_cargo_built_for_the_tests() {
    for (name, built) in [
        ("dmloc", env!("CARGO_BIN_EXE_dmloc")),
        ("dmloc-lab", env!("CARGO_BIN_EXE_dmloc-lab")),
        ("dmloc-ingest", env!("CARGO_BIN_EXE_dmloc-ingest")),
        ("dmloc-inference", env!("CARGO_BIN_EXE_dmloc-inference")),
        ("dmloc-markov-grid", env!("CARGO_BIN_EXE_dmloc-markov-grid")),
    ] {
        assert_eq!(dmloc_tests::bin(name), std::path::Path::new(built));
    }
}
