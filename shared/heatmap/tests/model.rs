//! The networks on tiny configurations: shapes, learning, save → load, model cards.

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use dmloc_heatmap::model::{CARD_FORMAT, Metrics, ModelCard, TrainingInfo};
use dmloc_heatmap::net::{HeatmapNet, PoseNet};
use dmloc_heatmap::target::{MapFrame, batch_targets, head_loss};
use dmloc_heatmap::{Arch, ModelConfig, PoseRegressor, SensorModel};

fn tiny(arch: Arch) -> ModelConfig {
    ModelConfig::tiny(arch)
}

const MAP: MapFrame = MapFrame {
    origin_m: [0.0, 0.0],
    extent_m: [40.0, 40.0],
};

fn images(n: usize, seed: u32) -> Tensor {
    let data: Vec<f32> = (0..n * 3 * 24 * 32)
        .map(|i| {
            ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32
                / (1u32 << 24) as f32
        })
        .collect();
    Tensor::from_vec(data, (n, 3, 24, 32), &Device::Cpu).unwrap()
}

#[test]
fn output_shapes_at_every_scale() {
    let cfg = tiny(Arch::Heatmap);
    assert_eq!(cfg.heatmap_size(), 16);
    assert_eq!(cfg.head_sizes(), vec![8, 16]);
    let vm = VarMap::new();
    let net =
        HeatmapNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let heads = net.forward(&images(3, 1), false).unwrap();
    assert_eq!(heads.len(), 2);
    assert_eq!(heads[0].dims(), &[3, 4, 8, 8]);
    assert_eq!(heads[1].dims(), &[3, 4, 16, 16]);
    // A sub-pixel last head doubles the finest heatmap, not the others.
    let sub = ModelConfig {
        subpixel_head: true,
        ..cfg.clone()
    };
    assert_eq!(sub.heatmap_size(), 32);
    assert_eq!(sub.head_sizes(), vec![8, 32]);
    let vm = VarMap::new();
    let net =
        HeatmapNet::new(&sub, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let heads = net.forward(&images(2, 1), false).unwrap();
    assert_eq!(heads[0].dims(), &[2, 4, 8, 8]);
    assert_eq!(heads[1].dims(), &[2, 4, 32, 32]);
    let sub3 = ModelConfig {
        subpixel_factor: 3,
        ..sub.clone()
    };
    assert_eq!(sub3.heatmap_size(), 48);
    assert_eq!(sub3.head_sizes(), vec![8, 48]);
    assert!(
        ModelConfig {
            subpixel_factor: 5,
            ..sub.clone()
        }
        .validate()
        .unwrap_err()
        .contains("subpixel_factor")
    );
    let pn = PoseNet::new(
        &tiny(Arch::Posenet),
        VarBuilder::from_varmap(&VarMap::new(), DType::F32, &Device::Cpu),
    )
    .unwrap();
    assert_eq!(pn.forward(&images(2, 1), false).unwrap().dims(), &[2, 4]);
    // The default and the paper's preset have the sizes they claim.
    assert_eq!(ModelConfig::small(Arch::Heatmap).heatmap_size(), 64);
    assert_eq!(
        ModelConfig::small(Arch::Heatmap).head_sizes(),
        vec![8, 16, 32, 64]
    );
    assert_eq!(ModelConfig::paper(Arch::Heatmap).heatmap_size(), 256);
    assert_eq!(
        ModelConfig::paper(Arch::Heatmap).head_sizes(),
        vec![32, 64, 128, 256]
    );
}

#[test]
fn loss_falls_on_a_tiny_batch() {
    let cfg = tiny(Arch::Heatmap);
    let vm = VarMap::new();
    let net =
        HeatmapNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let x = images(4, 7);
    let pos = [(5.0, 5.0), (30.0, 10.0), (20.0, 35.0), (12.0, 22.0)];
    let targets = batch_targets(
        &MAP,
        &cfg.head_sizes(),
        &pos,
        cfg.target_sigma_m,
        cfg.bands,
        &Device::Cpu,
    )
    .unwrap();
    let loss = || {
        let heads = net.forward(&x, true).unwrap();
        let mut t = Tensor::zeros((), DType::F32, &Device::Cpu).unwrap();
        for (h, (b, v)) in heads.iter().zip(&targets) {
            t = (t + head_loss(h, b, v).unwrap()).unwrap();
        }
        t
    };
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: 3e-3,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let first = loss().to_scalar::<f32>().unwrap();
    for _ in 0..15 {
        opt.backward_step(&loss()).unwrap();
    }
    let last = loss().to_scalar::<f32>().unwrap();
    assert!(last < 0.7 * first, "loss {first} → {last}");
}

/// A freshly initialised network of `cfg`, saved with its card at `path`.
fn saved_net(cfg: &ModelConfig, path: &std::path::Path) -> HeatmapNet {
    let vm = VarMap::new();
    let net = HeatmapNet::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    vm.save(path).unwrap();
    card(cfg).save(path).unwrap();
    net
}

/// A network of shape `cfg` started by `--init-from` from the model at `path` (its camera
/// `camera` for a rig's forward one): the network, its variables, how many were copied.
fn started_from(
    cfg: &ModelConfig,
    path: &std::path::Path,
    camera: usize,
) -> (HeatmapNet, VarMap, usize) {
    let vm = VarMap::new();
    let net = HeatmapNet::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let copied = dmloc_heatmap::train::init_from_model(&vm, cfg, path, camera).unwrap();
    (net, vm, copied)
}

/// The largest absolute difference of two tensors of one shape.
fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn card(cfg: &ModelConfig) -> ModelCard {
    ModelCard {
        format: CARD_FORMAT,
        model: cfg.clone(),
        map: MAP,
        world_seed: Some(1),
        training: TrainingInfo {
            command: "test".into(),
            data: "none".into(),
            seed: 1,
            epochs: 0,
            batch: 1,
            lr: 0.0,
            lr_step_epochs: 1,
            gamma: 1.0,
            frames_train: 0,
            frames_val: 0,
        },
        metrics: Metrics::default(),
        calibration: None,
    }
}

#[test]
fn save_then_load_gives_identical_outputs_and_cards_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.safetensors");
    let cfg = tiny(Arch::Heatmap);
    let vm = VarMap::new();
    let net =
        HeatmapNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    vm.save(&path).unwrap();
    card(&cfg).save(&path).unwrap();
    let x = images(2, 3);
    let before: Vec<f32> = net
        .forward(&x, false)
        .unwrap()
        .last()
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let model = SensorModel::load(&path, Some(&MAP)).unwrap();
    let heads_after = model.planes_from_input(&x).unwrap();
    assert_eq!(heads_after.len(), 2);
    assert_eq!(heads_after[0].len(), 16 * 16);
    // Same logits → same planes: recompute the plane from the saved net's logits.
    let logits = Tensor::from_vec(before, (2, 4, 16, 16), &Device::Cpu).unwrap();
    let want = dmloc_heatmap::target::plane_from_logits(&logits, 1)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let got: Vec<f32> = heads_after.concat();
    // The loaded model runs the inference forward (batch norms folded): f32 rounding.
    assert_eq!(got.len(), want.len());
    let worst = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-6, "outputs differ after save → load by {worst}");

    // A different map is refused, naming the card.
    let other = MapFrame {
        origin_m: [0.0, 0.0],
        extent_m: [80.0, 80.0],
    };
    let e = SensorModel::load(&path, Some(&other))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("tiny.card.json") && e.contains("extent"), "{e}");
    // A heatmap model loaded as PoseNet is refused.
    let e = PoseRegressor::load(&path, None).err().unwrap().to_string();
    assert!(e.contains("model.arch") && e.contains("posenet"), "{e}");
    // A card that claims another architecture than the weights hold is refused.
    let mut wrong = card(&cfg);
    wrong.model.decoder_widths = vec![16, 8, 4];
    wrong.save(&path).unwrap();
    let e = SensorModel::load(&path, None).err().unwrap().to_string();
    assert!(e.contains("do not fit"), "{e}");
    // No card at all.
    std::fs::remove_file(dir.path().join("tiny.card.json")).unwrap();
    let e = SensorModel::load(&path, None).err().unwrap().to_string();
    assert!(e.contains("tiny.card.json"), "{e}");
    // No weights.
    let e = SensorModel::load(&dir.path().join("missing.safetensors"), None)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("missing.safetensors") && e.contains("not found"),
        "{e}"
    );
}

#[test]
fn oversized_cards_are_refused_before_anything_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.safetensors");
    std::fs::write(&path, b"not weights").unwrap();
    for (field, value) in [
        ("bridge_size", "100000"),
        ("bands", "100000"),
        ("target_sigma_m", "1e300"),
    ] {
        let mut c = card(&tiny(Arch::Heatmap));
        let mut v = serde_json::to_value(&c).unwrap();
        v["model"][field] = serde_json::from_str(value).unwrap();
        c = serde_json::from_value(v).unwrap();
        c.save(&path).unwrap();
        let err = SensorModel::load(&path, None)
            .err()
            .expect("refused")
            .to_string();
        assert!(
            err.contains("card") && err.contains(field.split('_').next().unwrap()),
            "{field}: {err}"
        );
    }
    // A card that is not a regular file is refused without reading it.
    let card_path = dmloc_heatmap::card_path(&path);
    std::fs::remove_file(&card_path).unwrap();
    std::fs::create_dir(&card_path).unwrap();
    let err = SensorModel::load(&path, None)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("not a regular file"), "{err}");
}

/// A rig's network started from a one-camera model gives that model's heatmaps from its
/// forward view whatever the other cameras see (their bridge weights start at 0), its
/// floor head gives one logit per floor, and the sensor model returns one plane per floor
/// that sums to the plane.
#[test]
fn a_rig_started_from_one_camera_reproduces_it_and_splits_the_plane_by_floor() {
    let dir = tempfile::tempdir().unwrap();
    let one_path = dir.path().join("one.safetensors");
    let cfg = tiny(Arch::Heatmap);
    let one = saved_net(&cfg, &one_path);

    let rig_cfg = ModelConfig {
        cameras: 3,
        floors: 3,
        ..cfg.clone()
    };
    rig_cfg.validate().unwrap();
    let centre = 1;
    let (rig, rig_vm, copied) = started_from(&rig_cfg, &one_path, centre);
    assert!(copied > 10, "{copied} variables copied");

    // Two frame sets: the forward views are `x`, the side views noise.
    let x = images(2, 11);
    let side = images(4, 99);
    let mut views = Vec::new();
    for b in 0..2 {
        views.push(side.get(2 * b).unwrap());
        views.push(x.get(b).unwrap());
        views.push(side.get(2 * b + 1).unwrap());
    }
    let rig_x = Tensor::stack(&views, 0).unwrap();
    assert_eq!(rig_x.dims(), &[6, 3, 24, 32]);
    let want = one.forward(&x, false).unwrap();
    let got = rig.forward_all(&rig_x, false).unwrap();
    for (w, g) in want.iter().zip(&got.heads) {
        assert_eq!(w.dims(), g.dims());
        let d = max_abs_diff(w, g);
        assert!(d < 1e-4, "rig heads differ from the one-camera net by {d}");
    }
    assert_eq!(got.floor_logits.unwrap().dims(), &[2, 3]);

    // Saved with its card, the sensor model gives three planes summing to the plane.
    let rig_path = dir.path().join("rig.safetensors");
    rig_vm.save(&rig_path).unwrap();
    card(&rig_cfg).save(&rig_path).unwrap();
    let model = SensorModel::load(&rig_path, Some(&MAP)).unwrap();
    assert_eq!((model.cameras(), model.floors()), (3, 3));
    let img = vec![128u8; 32 * 24 * 3];
    let set: Vec<(&[u8], usize, usize)> = (0..3).map(|_| (img.as_slice(), 32, 24)).collect();
    let planes = model.floor_planes(&set).unwrap();
    assert_eq!(planes.len(), 3);
    let plane = model.plane_set(&set).unwrap();
    for k in 0..plane.len() {
        let s: f32 = planes.iter().map(|p| p[k]).sum();
        assert!((s - plane[k]).abs() <= 1e-5 * plane[k].max(1.0), "cell {k}");
    }
    // A frame set of the wrong size is refused, naming the key.
    let e = model.floor_planes(&set[..1]).unwrap_err().to_string();
    assert!(e.contains("model.cameras"), "{e}");
    // A one-camera model cannot start a PoseNet.
    let pn = tiny(Arch::Posenet);
    let e = dmloc_heatmap::train::init_from_model(&VarMap::new(), &pn, &one_path, 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot start"), "{e}");
}

/// A sub-pixel network started from a plain one gives its coarse heads unchanged and its
/// finest head as the plain one's repeated r × r (r = 2 and 3): fine-tuning starts from
/// the model.
#[test]
fn a_subpixel_head_started_from_a_plain_one_repeats_it_r_by_r() {
    let dir = tempfile::tempdir().unwrap();
    let plain_path = dir.path().join("plain.safetensors");
    let cfg = tiny(Arch::Heatmap);
    let plain = saved_net(&cfg, &plain_path);
    let x = images(2, 5);
    let want = plain.forward(&x, false).unwrap();
    for r in [2usize, 3] {
        let sub_cfg = ModelConfig {
            subpixel_head: true,
            subpixel_factor: r,
            ..cfg.clone()
        };
        let (sub, sub_vm, copied) = started_from(&sub_cfg, &plain_path, 0);
        let total = sub_vm.all_vars().len();
        assert_eq!(
            copied, total,
            "r {r}: every variable started from the plain model"
        );

        let got = sub.forward(&x, false).unwrap();
        let n = want.len();
        for (w, g) in want[..n - 1].iter().zip(&got[..n - 1]) {
            assert!(max_abs_diff(w, g) < 1e-5, "r {r}: a coarse head changed");
        }
        let (b, bands, s, _) = want[n - 1].dims4().unwrap();
        assert_eq!(got[n - 1].dims(), &[b, bands, r * s, r * s]);
        let w = want[n - 1].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let g = got[n - 1].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut worst = 0f32;
        for i in 0..b * bands {
            for row in 0..r * s {
                for c in 0..r * s {
                    let fine = g[(i * r * s + row) * r * s + c];
                    let coarse = w[(i * s + row / r) * s + c / r];
                    worst = worst.max((fine - coarse).abs());
                }
            }
        }
        assert!(
            worst < 1e-5,
            "r {r}: sub-cells differ from their cell by {worst}"
        );
    }
}

/// A full-resolution stem started from a plain one, fed frames twice as fine, gives the
/// plain network's output on those frames 2 × box-downsampled (every head within 1e-5,
/// f32 sums in another order): fine-tuning starts from the model.
#[test]
fn a_full_resolution_stem_started_from_a_plain_one_computes_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let plain_path = dir.path().join("plain.safetensors");
    let cfg = tiny(Arch::Heatmap);
    let plain = saved_net(&cfg, &plain_path);

    let full_cfg = ModelConfig {
        input: [2 * cfg.input[0], 2 * cfg.input[1]],
        full_res_stem: true,
        ..cfg.clone()
    };
    assert_eq!(full_cfg.encoder_output(), cfg.encoder_output());
    let (full, full_vm, copied) = started_from(&full_cfg, &plain_path, 0);
    assert_eq!(copied, full_vm.all_vars().len(), "every variable started");

    let [w, h] = full_cfg.input;
    let n = 3;
    let fine: Vec<f32> = (0..n * 3 * w * h)
        .map(|i| ((i as u32).wrapping_mul(2654435761) >> 8) as f32 / (1u32 << 24) as f32)
        .collect();
    let fine = Tensor::from_vec(fine, (n, 3, h, w), &Device::Cpu).unwrap();
    let coarse = fine.avg_pool2d(2).unwrap();
    let want = plain.forward(&coarse, false).unwrap();
    let got = full.forward(&fine, false).unwrap();
    assert_eq!(want.len(), got.len());
    for (k, (a, b)) in want.iter().zip(&got).enumerate() {
        assert_eq!(a.dims(), b.dims());
        let d = max_abs_diff(a, b);
        assert!(d < 1e-5, "head {k} differs by {d}");
    }
    // A stem that does not spread its taps is not the plain one: the check can fail.
    let broken = full_vm
        .data()
        .lock()
        .unwrap()
        .get("encoder.stem.conv.weight")
        .unwrap()
        .clone();
    let t = broken.as_tensor().clone();
    broken.set(&(t * 1.5).unwrap()).unwrap();
    let off = full.forward(&fine, false).unwrap();
    assert!(max_abs_diff(want.last().unwrap(), off.last().unwrap()) > 1e-3);
}

/// Random values in [0, 1) from a seed (a hash, no state to thread through).
fn uniform(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let h = (i as u32 ^ seed.rotate_left(7))
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(40503));
            ((h ^ (h >> 15)).wrapping_mul(2246822519) >> 8) as f32 / (1u32 << 24) as f32
        })
        .collect()
}

/// The inference forward (batch norms folded, channel-major layers) against the
/// network's own eval-mode forward, on random weights, random batch-norm statistics (so
/// the folding is exercised) and random images, for every shape option: the finest
/// logits and the floor logits within 1e-4 of the largest reference value (f32 sums in
/// another order).
#[test]
fn inference_forward_matches_the_network() {
    let small_rig = ModelConfig {
        cameras: 3,
        floors: 3,
        ..ModelConfig::small(Arch::Heatmap)
    };
    let t = tiny(Arch::Heatmap);
    let cases = [
        ("tiny", t.clone(), 2),
        (
            "tiny rig, two blocks per stage",
            ModelConfig {
                cameras: 3,
                floors: 3,
                blocks_per_stage: 2,
                ..t.clone()
            },
            2,
        ),
        (
            "sub-pixel head",
            ModelConfig {
                subpixel_head: true,
                ..t.clone()
            },
            1,
        ),
        (
            "sub-pixel head, r = 3, rig",
            ModelConfig {
                subpixel_head: true,
                subpixel_factor: 3,
                cameras: 3,
                floors: 3,
                ..t.clone()
            },
            1,
        ),
        (
            "full-resolution stem",
            ModelConfig {
                input: [64, 48],
                full_res_stem: true,
                ..t.clone()
            },
            2,
        ),
        ("the small rig", small_rig, 1),
    ];
    for (seed, (what, cfg, sets)) in cases.into_iter().enumerate() {
        let vm = VarMap::new();
        let net =
            HeatmapNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        for (k, (name, v)) in vm.data().lock().unwrap().iter().enumerate() {
            if v.dims().len() != 1 {
                continue;
            }
            let u = uniform(v.elem_count(), 1000 * seed as u32 + k as u32);
            let vals: Vec<f32> = if name.ends_with("running_var") {
                u.iter().map(|x| 0.3 + 2.0 * x).collect()
            } else {
                u.iter().map(|x| x - 0.5).collect()
            };
            v.set(&Tensor::from_vec(vals, v.dims(), &Device::Cpu).unwrap())
                .unwrap();
        }
        let fast = dmloc_heatmap::infer::InferenceNet::new(&cfg, &vm).unwrap();
        let [w, h] = cfg.input;
        let n = sets * cfg.cameras;
        let x = Tensor::from_vec(
            uniform(n * 3 * h * w, 77 + seed as u32),
            (n, 3, h, w),
            &Device::Cpu,
        )
        .unwrap();
        let want = net.forward_all(&x, false).unwrap();
        let got = fast.forward(&x).unwrap();
        let pairs = [
            (Some(want.heads.last().unwrap().clone()), Some(got.logits)),
            (want.floor_logits, got.floor_logits),
        ];
        for (part, (a, b)) in ["logits", "floor logits"].iter().zip(pairs) {
            let (Some(a), Some(b)) = (a, b) else {
                assert!(
                    cfg.floors == 1 && *part == "floor logits",
                    "{what}: {part} missing"
                );
                continue;
            };
            assert_eq!(a.dims(), b.dims(), "{what}: {part}");
            let scale = a
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            let d = max_abs_diff(&a, &b);
            assert!(
                d <= 1e-4 * scale.max(1.0),
                "{what}: {part} differ by {d} (scale {scale})"
            );
        }
    }
}

/// A batch of the wrong shape is an error naming the model's fields, not an index panic.
#[test]
fn inference_forward_rejects_a_wrong_shape() {
    let cfg = ModelConfig {
        cameras: 3,
        floors: 3,
        ..tiny(Arch::Heatmap)
    };
    let vm = VarMap::new();
    HeatmapNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let fast = dmloc_heatmap::infer::InferenceNet::new(&cfg, &vm).unwrap();
    let [w, h] = cfg.input;
    for (what, dims) in [
        ("two views of a three-camera rig", (2, 3, h, w)),
        ("one channel", (3, 1, h, w)),
        ("twice the width", (3, 3, h, 2 * w)),
    ] {
        let x = Tensor::zeros(dims, DType::F32, &Device::Cpu).unwrap();
        let err = fast
            .forward(&x)
            .err()
            .unwrap_or_else(|| panic!("{what}: accepted"));
        let msg = err.to_string();
        assert!(msg.contains("model.input"), "{what}: {msg}");
    }
    assert!(
        fast.forward(&Tensor::zeros((3, 3, h, w), DType::F32, &Device::Cpu).unwrap())
            .is_ok()
    );
}

/// The fast loss against the reference on random logits, bands and values (several
/// sizes, bands at every level): value within 1e-5 relative, every gradient within
/// 1e-6 absolute (f32; the two forms sum in different orders).
#[test]
fn fast_loss_matches_the_reference_and_its_gradient() {
    let mut seed = 0x2545_f491_u32;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        seed
    };
    for (b, n, s) in [(1, 2, 1), (2, 8, 5), (3, 4, 16), (2, 8, 33)] {
        let cells = b * s * s;
        let logits: Vec<f32> = (0..cells * n)
            .map(|_| (next() % 20_000) as f32 / 1000.0 - 10.0)
            .collect();
        let bands: Vec<u32> = (0..cells).map(|_| next() % n as u32).collect();
        let values: Vec<f32> = (0..cells)
            .map(|_| (next() % 1000) as f32 / 1000.0)
            .collect();
        let dev = Device::Cpu;
        let l = candle_core::Var::from_vec(logits, (b, n, s, s), &dev).unwrap();
        let bands = Tensor::from_vec(bands, (b, s, s), &dev).unwrap();
        let values = Tensor::from_vec(values, (b, s, s), &dev).unwrap();
        let fast = head_loss(l.as_tensor(), &bands, &values).unwrap();
        let slow =
            dmloc_heatmap::target::head_loss_reference(l.as_tensor(), &bands, &values).unwrap();
        let (f, r) = (
            fast.to_scalar::<f32>().unwrap(),
            slow.to_scalar::<f32>().unwrap(),
        );
        assert!(
            (f - r).abs() <= 1e-5 * r.abs().max(1.0),
            "{b}×{n}×{s}: {f} vs {r}"
        );
        let gf = fast.backward().unwrap();
        let gr = slow.backward().unwrap();
        let (gf, gr) = (gf.get(&l).unwrap(), gr.get(&l).unwrap());
        let d = max_abs_diff(gf, gr);
        assert!(d <= 1e-6, "{b}×{n}×{s}: gradients differ by {d}");
    }
}
