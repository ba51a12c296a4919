//! Property tests of every parser of outside input: the config TOML, TUM trajectories,
//! frames.csv, model cards, the pose file (warm start) and command-line durations. Random
//! and mutated inputs never panic, and every refusal names what it refused.

use dmloc_config::Config;
use proptest::prelude::*;
use std::path::Path;

/// A valid input with some of its bytes replaced, removed or duplicated.
fn mutated(base: &'static str) -> impl Strategy<Value = String> {
    let n = base.len();
    prop::collection::vec((0..n.max(1), any::<u8>(), 0u8..3), 0..8).prop_map(move |edits| {
        let mut b = base.as_bytes().to_vec();
        for (at, byte, op) in edits {
            let at = at.min(b.len().saturating_sub(1));
            match op {
                0 if !b.is_empty() => b[at] = byte,
                1 if !b.is_empty() => {
                    b.remove(at);
                }
                _ => b.insert(at, byte),
            }
        }
        String::from_utf8_lossy(&b).into_owned()
    })
}

/// Numbers a careless or hostile file holds.
fn wild_number() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("1.7e308".to_string()),
        Just("-1.7e308".to_string()),
        Just("1e-300".to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("18446744073709551616".to_string()),
        Just("9223372036854775807".to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
    ]
}

const CONFIG_KEYS: &[(&str, &str)] = &[
    ("map", "cell_m"),
    ("map", "theta_bins"),
    ("map", "size_cells"),
    ("map", "origin_m"),
    ("motion", "alpha"),
    ("motion", "kernel"),
    ("sensor", "floor"),
    ("sensor", "floor_evidence"),
    ("sensor", "exponent"),
    ("extract", "fit_radius_m"),
    ("extract", "top_k"),
    ("extract", "ok_mass"),
    ("extract", "covariance_scale"),
    ("extract", "heading_covariance_scale"),
    ("extract", "ok_floor_probability"),
    ("extract", "ok_support"),
    ("extract", "support_alpha"),
    ("extract", "evidence_floor"),
    ("extract", "evidence_alpha"),
    ("extract", "ok_evidence_nats"),
    ("recovery", "max_weight"),
    ("recovery", "from_plane"),
    ("recovery", "unsupported_below"),
    ("recovery", "unsupported_weight"),
    ("recovery.relocaliser", "sensor_floor"),
    ("recovery.relocaliser", "switch_nats"),
    ("recovery.relocaliser", "doubt_nats"),
    ("recovery.relocaliser", "drift_nats"),
    ("recovery.relocaliser", "from_plane"),
    ("recovery.relocaliser", "score_floor"),
    ("grid", "memory_budget_mib"),
    ("grid", "initial_sigma_m"),
    ("grid", "belief_downsample"),
    ("grid", "odometry_wait_ms"),
    ("grid", "max_speed_mps"),
    ("source", "real_time_factor"),
    ("source", "frame_size"),
    ("source", "frame_rate_hz"),
    ("source", "odometry_rate_hz"),
    ("source", "ack_timeout_s"),
    ("model", "top_bands"),
    ("supervisor", "grace_s"),
    ("supervisor.grid", "delay_ms"),
    ("supervisor.grid", "window_s"),
];

fn check_config(text: &str) -> Result<(), TestCaseError> {
    match Config::from_toml_str(text, "fuzz.toml") {
        Ok(cfg) => {
            // What parses and validates has a geometry whose sizes do not overflow.
            let g = cfg.geometry();
            let _ = g.volume_bytes();
            let _ = cfg.filter_params();
        }
        Err(e) => {
            let m = e.to_string();
            prop_assert!(
                m.contains("fuzz.toml") && (m.contains('`') || m.contains("TOML")),
                "{m}"
            );
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn config_toml_mutations_never_panic(text in mutated(dmloc_config::DEFAULT_TOML)) {
        check_config(&text)?;
    }

    #[test]
    fn config_values_out_of_bounds_are_named(
        k in 0..CONFIG_KEYS.len(),
        v in wild_number(),
        array in any::<bool>(),
    ) {
        let (table, key) = CONFIG_KEYS[k];
        let value = if array { format!("[{v}, {v}, {v}, {v}]") } else { v };
        check_config(&format!("[{table}]\n{key} = {value}\n"))?;
    }

    #[test]
    fn config_random_text_never_panics(text in "\\PC{0,200}") {
        check_config(&text)?;
    }

    #[test]
    fn tum_lines_never_panic(
        lines in prop::collection::vec(
            prop::collection::vec(wild_number(), 0..10).prop_map(|v| v.join(" ")),
            0..6,
        )
    ) {
        let text = lines.join("\n");
        match dmloc_eval::parse_tum(&text, "fuzz.tum") {
            Ok(poses) => {
                for p in &poses {
                    prop_assert!(p.stamp_s >= 0.0 && p.stamp_s <= dmloc_eval::tum::MAX_STAMP_S);
                    let _ = p.stamp_ns();
                    let _ = p.to_planar();
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.starts_with("fuzz.tum:"), "{m}");
            }
        }
    }

    #[test]
    fn tum_mutations_never_panic(text in mutated("# t\n0.1 1 2 0 0 0 0 1\n0.2 1.5 2 0 0 0 0.1 0.99\n")) {
        if let Err(e) = dmloc_eval::parse_tum(&text, "fuzz.tum") {
            let m = e.to_string();
            prop_assert!(m.starts_with("fuzz.tum:"), "{m}");
        }
    }

    #[test]
    fn warm_start_and_pose_file_never_panic(
        parts in prop::collection::vec(wild_number(), 0..17),
        sep in prop_oneof![Just(","), Just(", "), Just(";"), Just(",,")],
    ) {
        let text = parts.join(sep);
        let cfg = Config::embedded_default().unwrap();
        match dmloc_runtime::WarmStart::parse(&text) {
            Ok(w) => {
                // A parsed pose is either usable or refused with a reason.
                if let Err(why) = w.check(&cfg) {
                    prop_assert!(!why.is_empty());
                } else {
                    prop_assert!(w.pose_in_map.iter().all(|v| v.is_finite()));
                    prop_assert!([0, 4, 8].iter().all(|&i| w.covariance[i] > 0.0));
                }
            }
            Err(why) => prop_assert!(
                why.contains("expected 15") || why.contains("element") || why.contains("seq")
                    || why.contains("stamp_ns") || why.contains("status") || why.contains("floor"),
                "{why}"
            ),
        }
    }

    #[test]
    fn cli_durations_and_rates_are_bounded_or_named(v in any::<f64>(), w in wild_number()) {
        for v in [v, w.parse::<f64>().unwrap_or(f64::NAN)] {
            match dmloc_config::duration_s("--timeout-s", v) {
                Ok(d) => {
                    prop_assert!(d.as_secs_f64() <= 86_400.0);
                    let _ = std::time::Instant::now() + d;
                }
                Err(e) => prop_assert!(e.to_string().contains("`--timeout-s`")),
            }
            match dmloc_config::check_real_time_factor("--rtf", v) {
                Ok(()) => {
                    // What the ingest does with it: the time until an hour of stamps.
                    if v > 0.0 {
                        let _ = std::time::Duration::from_secs_f64(3600.0 / v);
                    }
                }
                Err(e) => prop_assert!(e.to_string().contains("`--rtf`")),
            }
        }
    }
}

/// A one-frame dataset in `dir` with `csv` as its frames.csv.
fn dataset(dir: &Path, csv: &str) {
    std::fs::create_dir_all(dir.join("frames")).unwrap();
    std::fs::write(dir.join("frames/000000.png"), b"").unwrap();
    std::fs::write(dir.join("frames.csv"), csv).unwrap();
    let tum = "0 1 1 0 0 0 0 1\n";
    std::fs::write(dir.join("groundtruth.tum"), tum).unwrap();
    std::fs::write(dir.join("odometry.tum"), tum).unwrap();
    std::fs::write(
        dir.join("map.toml"),
        "origin_m = [0.0, 0.0]\ncell_m = 0.5\nsize_cells = [160, 160]\nextent_m = [80.0, 80.0]\n",
    )
    .unwrap();
}

fn csv_field() -> impl Strategy<Value = String> {
    prop_oneof![
        wild_number(),
        Just("frames/000000.png".to_string()),
        Just("../../x.png".to_string()),
        Just("/etc/passwd".to_string()),
        Just("frames/../../x".to_string()),
        Just("".to_string()),
        "[a-z./]{0,12}",
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn frames_csv_never_panics_and_never_leaves_the_directory(
        rows in prop::collection::vec(prop::collection::vec(csv_field(), 0..5), 0..5),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        let csv: Vec<String> = rows.iter().map(|r| r.join(",")).collect();
        dataset(&dir, &format!("seq,stamp_ns,file\n{}\n", csv.join("\n")));
        match dmloc_world::dataset::Dataset::open(&dir) {
            Ok(ds) => {
                let root = dir.canonicalize().unwrap();
                for f in &ds.frames {
                    // Lexically inside; whatever exists of it resolves inside too.
                    prop_assert!(f.path.starts_with(&dir), "{:?}", f.path);
                    if let Some(r) = f.path.ancestors().find_map(|a| a.canonicalize().ok()) {
                        prop_assert!(r.starts_with(&root), "{r:?}");
                    }
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains("frames.csv:"), "{m}");
            }
        }
    }

    #[test]
    fn model_cards_never_panic_and_are_named(
        edits in prop::collection::vec((0..8usize, wild_number()), 0..4),
        garble in mutated(r#"{"format":1,"model":{"arch":"heatmap","input":[64,48]}}"#),
        whole in any::<bool>(),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let weights = tmp.path().join("m.safetensors");
        let card_path = tmp.path().join("m.card.json");
        let shipped = dmloc_tests::workspace_root().join("models/heatmap.card.json");
        let text = if whole {
            garble
        } else {
            let mut card: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(shipped).unwrap()).unwrap();
            let keys = ["bridge_size", "bands", "top_bands", "target_sigma_m", "blocks_per_stage",
                        "base_blocks", "input", "encoder_widths"];
            for (k, v) in edits {
                let v: serde_json::Value = serde_json::from_str(&v)
                    .unwrap_or_else(|_| serde_json::Value::String(v.clone()));
                card["model"][keys[k]] = v;
            }
            card.to_string()
        };
        std::fs::write(&card_path, text).unwrap();
        if let Err(e) = dmloc_heatmap::ModelCard::load(&weights) {
            let m = e.to_string();
            prop_assert!(m.contains("m.card.json"), "{m}");
        }
    }
}
