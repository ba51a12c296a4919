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
        }
    }
    for png in [
        "traj2_trajectories.png",
        "traj3_trajectories.png",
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
