//! The offline comparison end to end on a tiny dataset and tiny models: simulate → train
//! both networks → evaluate, as a user runs them.

use dmloc_tests::{dmloc, simulate_tiny, train_tiny};

#[test]
fn simulate_train_evaluate_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    simulate_tiny(&data, 30);
    let traj1 = data.join("traj1");
    for arch in ["heatmap", "posenet"] {
        let out = d.join(format!("{arch}.safetensors"));
        let stdout = train_tiny(&traj1, &out, arch);
        assert!(stdout.contains("1 epochs"), "{stdout}");
        let card = std::fs::read_to_string(d.join(format!("{arch}.card.json"))).unwrap();
        assert!(
            card.contains("\"command\": \"dmloc train")
                && card.contains(&format!("\"arch\": \"{arch}\"")),
            "{card}"
        );
    }
    let res = d.join("results");
    // `dmloc evaluate` on this dataset with the models trained above.
    let evaluate = |traj: &str, json: bool| {
        let (heatmap, posenet) = (d.join("heatmap.safetensors"), d.join("posenet.safetensors"));
        let mut args = vec![
            "evaluate",
            "--data",
            data.to_str().unwrap(),
            "--traj",
            traj,
            "--heatmap",
            heatmap.to_str().unwrap(),
            "--posenet",
            posenet.to_str().unwrap(),
            "--out",
            res.to_str().unwrap(),
        ];
        if json {
            args.push("--json");
        }
        dmloc(&args)
    };
    let (ok, json, err) = evaluate("2,3", true);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let trajs = v["trajectories"].as_array().unwrap();
    assert_eq!(trajs.len(), 2);
    for t in trajs {
        let methods: Vec<&str> = t["rows"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["method"].as_str().unwrap())
            .collect();
        assert_eq!(
            &methods[..4],
            [
                "Raw odometry",
                "PoseNet",
                "Heatmap only (H)",
                "Heatmap + odometry (H+O)"
            ]
        );
        for r in t["rows"].as_array().unwrap() {
            assert!(
                r["rmse_m"].as_f64().unwrap().is_finite() && r["frames"].as_u64().unwrap() == 30,
                "{r}"
            );
            let recall: Vec<f64> = ["recall_1m", "recall_3m", "recall_5m"]
                .iter()
                .map(|k| r[k].as_f64().unwrap())
                .collect();
            assert!(
                (0.0..=1.0).contains(&recall[0])
                    && recall[0] <= recall[1]
                    && recall[1] <= recall[2],
                "{r}"
            );
            assert!(
                r["max_m"].as_f64().unwrap() >= r["median_m"].as_f64().unwrap(),
                "{r}"
            );
        }
        // The status shares of every filter run add up to one frame each.
        for h in [&t["honesty"], &t["honesty_unknown_start"]] {
            let total: f64 = ["share_ok", "share_ambiguous", "share_lost"]
                .iter()
                .map(|k| h[k].as_f64().unwrap())
                .sum();
            assert!((total - 1.0).abs() < 1e-9, "{h}");
            assert_eq!(h["frames"], 30, "{h}");
        }
        // 30 frames are too few for a kidnapping trial (100 before and 150 after a jump).
        assert_eq!(t["kidnap"]["trials"], 0, "{t}");
    }
    // The raw-odometry row is what `dmloc eval` says of the same files.
    let odo = res.join("traj2_odometry.tum");
    let gt = data.join("traj2/groundtruth.tum");
    let (ok, eval_json, err) = dmloc(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        odo.to_str().unwrap(),
        "--max-diff-s",
        "0.001",
        "--json",
    ]);
    assert!(ok, "{err}");
    let e: serde_json::Value = serde_json::from_str(&eval_json).unwrap();
    let row = &trajs[0]["rows"][0];
    let (a, b) = (
        row["rmse_m"].as_f64().unwrap(),
        e["ape_m"]["rmse"].as_f64().unwrap(),
    );
    assert!((a - b).abs() < 1e-9, "evaluate {a} vs eval {b}");
    for png in [
        "traj2_trajectories.png",
        "traj3_trajectories.png",
        "traj2_errors.png",
        "heatmap_examples.png",
    ] {
        assert!(image::open(res.join(png)).is_ok(), "{png}");
    }
    // A model whose card names another map is refused before anything runs.
    let card_path = d.join("heatmap.card.json");
    let card = std::fs::read_to_string(&card_path)
        .unwrap()
        .replace("80.0", "120.0");
    std::fs::write(&card_path, card).unwrap();
    let (ok, _, err) = evaluate("2", false);
    assert!(
        !ok && err.contains("heatmap.card.json") && err.contains("extent"),
        "{err}"
    );
}

/// `dmloc train --resume` continues the same optimisation: one epoch, then a resumed
/// second, writes exactly the weights of two epochs in one go; the card lists both
/// commands.
#[test]
fn a_resumed_training_equals_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    simulate_tiny(&data, 24);
    let traj1 = data.join("traj1");
    let train = |out: &std::path::Path, epochs: &str, resume: bool| {
        let mut args = vec![
            "train",
            "--data",
            traj1.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--preset",
            "tiny",
            "--epochs",
            epochs,
            "--batch",
            "8",
            "--lr",
            "0.003",
            "--lr-step",
            "1",
        ];
        if resume {
            args.push("--resume");
        }
        let (ok, _, err) = dmloc(&args);
        assert!(ok, "{err}");
        assert!(!err.contains("fresh optimiser moments"), "{err}");
    };
    let straight = d.join("straight.safetensors");
    train(&straight, "2", false);
    let resumed = d.join("resumed.safetensors");
    train(&resumed, "1", false);
    let after_one = std::fs::read(&resumed).unwrap();
    train(&resumed, "2", true);
    let (a, b) = (
        std::fs::read(&straight).unwrap(),
        std::fs::read(&resumed).unwrap(),
    );
    assert_ne!(after_one, b, "the resumed epoch changed nothing");
    assert!(
        a == b,
        "resumed weights differ from the uninterrupted run's"
    );
    let card = std::fs::read_to_string(d.join("resumed.card.json")).unwrap();
    assert!(
        card.contains("--epochs 1") && card.contains("--epochs 2") && card.contains("--resume"),
        "{card}"
    );
}
