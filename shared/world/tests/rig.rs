//! A camera rig: every time step a frame set, one image per camera, written to and read
//! from the dataset format; single-camera sets read as before.

use dmloc_world::dataset::{Dataset, DatasetSpec, write_dataset};
use dmloc_world::*;

fn rig_spec(frames: usize) -> DatasetSpec {
    let mut spec = DatasetSpec::default_set().remove(1);
    spec.max_frames = frames;
    spec.rig = RigCamera::three_front(&spec.camera);
    spec
}

#[test]
fn a_rig_writes_one_frame_set_per_step_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let spec = rig_spec(6);
    write_dataset(dir.path(), &spec, &|_, _| {}).unwrap();
    let csv = std::fs::read_to_string(dir.path().join("frames.csv")).unwrap();
    assert!(csv.starts_with("seq,stamp_ns,centre,left,right\n"), "{csv}");
    assert!(
        csv.contains("0,0,frames/centre/000000.png,frames/left/000000.png,frames/right/000000.png")
    );
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.cameras, ["centre", "left", "right"]);
    assert_eq!(ds.frames.len(), 6);
    let (w, h) = (spec.camera.width_px, spec.camera.height_px);
    let set = ds.load_frame_set(3, w, h).unwrap();
    assert_eq!(set.len(), 3);
    // The three look different ways: no two images alike.
    for (a, b) in [(0, 1), (1, 2), (0, 2)] {
        let same = set[a].iter().zip(&set[b]).filter(|(p, q)| p == q).count();
        assert!(
            same < set[a].len() / 4,
            "cameras {a} and {b}: {same} equal values"
        );
    }
    // The first camera's image is what single-camera readers get.
    assert_eq!(ds.load_frame(3, w, h).unwrap(), set[0]);
    // world.toml keeps the rig, so the set regenerates byte for byte.
    let again = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(dir.path().join("world.toml")).unwrap();
    let spec2: DatasetSpec = toml::from_str(&text).unwrap();
    assert_eq!(spec2.rig, spec.rig);
    write_dataset(again.path(), &spec2, &|_, _| {}).unwrap();
    for cam in ["left", "centre", "right"] {
        let f = format!("frames/{cam}/000005.png");
        assert_eq!(
            std::fs::read(dir.path().join(&f)).unwrap(),
            std::fs::read(again.path().join(&f)).unwrap(),
            "{f}"
        );
    }
}

#[test]
fn the_side_cameras_look_aside_from_the_corners() {
    // From the middle of an aisle heading east, the left camera sees the bay row on the
    // left (north) and the right one the row on the right, nearer than straight ahead.
    let layout = Layout::generate(&WorldParams::default());
    let scene = Scene::new(&layout, &DayParams::default());
    let rig = RigCamera::three_front(&CameraParams::default());
    let aisle = layout.aisles_x[2];
    let (x, y) = (0.5 * (aisle.a[0] + aisle.b[0]), aisle.a[1]);
    let horizon = rig[0].camera.height_px / 2;
    let centre_col = rig[0].camera.width_px / 2;
    let dist = |k: usize| {
        scene
            .probe(&rig[k].camera, x, y, 0.0, centre_col, horizon)
            .1
    };
    let (centre, left, right) = (dist(0), dist(1), dist(2));
    assert!(
        left < 10.0 && right < 10.0,
        "left {left} m, right {right} m"
    );
    assert!(centre > 20.0, "centre {centre} m");
    let row_side = |k: usize, probe_y: f64| {
        let c = &rig[k].camera;
        let yaw = 0.0f64 + c.yaw_deg.to_radians();
        let cam_y = y + c.left_m;
        (cam_y + dist(k) * yaw.sin() - probe_y).signum()
    };
    assert_eq!(row_side(1, y), 1.0, "the left camera looks north");
    assert_eq!(row_side(2, y), -1.0, "the right camera looks south");
}

#[test]
fn bad_rigs_and_bad_frame_lists_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = rig_spec(2);
    spec.rig[2].name = "centre".into();
    let e = write_dataset(dir.path(), &spec, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("rig[2].name"), "{e}");
    let mut spec = rig_spec(2);
    spec.rig[1].name = "Centre/..".into();
    let e = write_dataset(dir.path(), &spec, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("rig[1].name"), "{e}");
    let mut spec = rig_spec(2);
    spec.rig[1].camera.width_px = 64;
    let e = write_dataset(dir.path(), &spec, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("rig[1].camera"), "{e}");
    // A frame set missing a camera's file names the line and what it expects.
    write_dataset(dir.path(), &rig_spec(2), &|_, _| {}).unwrap();
    let csv = dir.path().join("frames.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let cut = text.replace(",frames/right/000001.png", "");
    std::fs::write(&csv, cut).unwrap();
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("frames.csv:3"), "{e}");
    assert!(e.contains("expected seq,stamp_ns,centre,left,right"), "{e}");
    for bad in [
        "seq,stamp\n0,0,a.png\n",
        "seq,stamp_ns,a,a\n0,0,x.png,y.png\n",
        "seqno,stamp_ns,a,b\n",
    ] {
        std::fs::write(&csv, bad).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("frames.csv:1") && e.contains("header"),
            "{bad:?}: {e}"
        );
    }
    // A single-camera header reads whatever it names its columns, as it always did.
    std::fs::write(&csv, "seq,stamp,image\n0,0,frames/centre/000000.png\n").unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!((ds.cameras.len(), ds.frames.len()), (1, 1));
}
