//! The shipped bindings (`bindings/c/dmloc_msgs.h`, `bindings/python/dmloc_msgs.py`) have
//! Rust's layouts: every payload's iceoryx2 type name, size, alignment and every field's
//! offset, compiled with the C compiler and read back through Python's ctypes.
//!
//! Needs a C compiler (`CC`, else `cc`) and Python 3 (`DMLOC_PYTHON`, else `python3`).

// `ZeroCopySend::type_name` is an unsafe fn.
#![allow(unsafe_code)]

use dmloc_msgs::iceoryx2::prelude::ZeroCopySend;
use dmloc_msgs::*;
use std::collections::BTreeMap;
use std::mem::{align_of, offset_of, size_of};
use std::path::PathBuf;
use std::process::Command;

/// type name → (size, alignment, field → offset)
type Layouts = BTreeMap<String, (usize, usize, BTreeMap<String, usize>)>;

macro_rules! layouts {
    ($($ty:ty { $($field:ident),* $(,)? })*) => {{
        let mut all = Layouts::new();
        $(
            // SAFETY: `type_name` only returns the derive's string constant.
            let name = unsafe { <$ty as ZeroCopySend>::type_name() }.to_owned();
            let fields: BTreeMap<String, usize> =
                [$((stringify!($field).to_owned(), offset_of!($ty, $field))),*].into();
            all.insert(name, (size_of::<$ty>(), align_of::<$ty>(), fields));
        )*
        all
    }};
}

fn rust() -> Layouts {
    layouts! {
        Header { layout_version, _pad, seq, stamp_ns, source_seq, source_stamp_ns }
        Pose2 { x_m, y_m, yaw_rad }
        Mode { x_m, y_m, yaw_rad, mass, floor, _pad }
        LikelihoodHeader { header, width, height, origin_x_m, origin_y_m, cell_m, frames_dropped, frames_rejected, plane_count, _pad }
        BeliefHeader { header, width, height, origin_x_m, origin_y_m, cell_m }
        PoseEstimate { header, pose_in_map, covariance, status, mode_count, entropy_nats, modes, map_to_odom, odom_age_ns, inputs_dropped, inputs_rejected, floor, floor_count, floor_probability }
        FrameHeader { header, width, height, stride_bytes, pixel_format, camera_id, camera_count }
        Odometry { header, pose_in_odom, linear_velocity_mps, angular_velocity_radps, flags, _pad }
        GroundTruth { header, pose_in_map }
        ServiceHealth { name, state, restarts, drops, rejected, last_error, pid, _pad }
        Health { header, count, _pad, services }
        ControlRequest { header, kind, floor, pose_in_map, covariance }
        ControlResponse { header, ok, status, pose_in_map, covariance, entropy_nats, message }
    }
}

fn bindings() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("bindings")
}

/// Lines "TYPE size N", "TYPE align N", "TYPE.FIELD N" into layouts.
fn parse(text: &str) -> Layouts {
    let mut all = Layouts::new();
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w[..] {
            [ty, "size", n] => all.entry(ty.into()).or_default().0 = n.parse().unwrap(),
            [ty, "align", n] => all.entry(ty.into()).or_default().1 = n.parse().unwrap(),
            [tf, n] => {
                let (ty, f) = tf.split_once('.').unwrap();
                all.entry(ty.into())
                    .or_default()
                    .2
                    .insert(f.into(), n.parse().unwrap());
            }
            _ => panic!("unexpected line {line:?}"),
        }
    }
    all
}

#[test]
fn the_c_header_has_rusts_layouts() {
    let want = rust();
    let dir = tempfile::tempdir().unwrap();
    let mut c = String::from(
        "#include <stdio.h>\n#include <stddef.h>\n#include \"dmloc_msgs.h\"\nint main(void) {\n",
    );
    for (ty, (_, _, fields)) in &want {
        c += &format!("printf(\"{ty} size %zu\\n\", sizeof({ty}));\n");
        c += &format!("printf(\"{ty} align %zu\\n\", _Alignof({ty}));\n");
        for f in fields.keys() {
            c += &format!("printf(\"{ty}.{f} %zu\\n\", offsetof({ty}, {f}));\n");
        }
    }
    c += "return 0;\n}\n";
    let src = dir.path().join("layouts.c");
    std::fs::write(&src, c).unwrap();
    let exe = dir.path().join("layouts");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let out = Command::new(&cc)
        .args(["-std=c11", "-Wall", "-Werror", "-I"])
        .arg(bindings().join("c"))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("running the C compiler {cc}: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).output().unwrap();
    let got = parse(&String::from_utf8(run.stdout).unwrap());
    assert_eq!(got, want);
}

#[test]
fn the_python_module_has_rusts_layouts() {
    let want = rust();
    let python = std::env::var("DMLOC_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = r#"
import ctypes, sys
sys.path.insert(0, sys.argv[1])
import dmloc_msgs as m
for t in m.PAYLOADS:
    n = t.type_name()
    print(n, "size", ctypes.sizeof(t))
    print(n, "align", ctypes.alignment(t))
    for f, _ in t._fields_:
        print(f"{n}.{f}", getattr(t, f).offset)
"#;
    let out = Command::new(&python)
        .args(["-c", script])
        .arg(bindings().join("python"))
        .output()
        .unwrap_or_else(|e| panic!("running {python}: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = parse(&String::from_utf8(out.stdout).unwrap());
    assert_eq!(got, want);
    // The module's constants are the crate's.
    let consts = format!(
        "import sys; sys.path.insert(0, sys.argv[1]); import dmloc_msgs as m; \
         assert (m.LAYOUT_VERSION, m.MAX_MODES, m.MAX_SERVICES) == ({}, {}, {}); \
         assert (m.SERVICE_NAME_BYTES, m.LAST_ERROR_BYTES, m.CONTROL_MESSAGE_BYTES) == ({}, {}, {}); \
         assert m.DEFAULT_PREFIX == {:?} and m.PREFIX_ENV == {:?}",
        LAYOUT_VERSION,
        MAX_MODES,
        MAX_SERVICES,
        SERVICE_NAME_BYTES,
        LAST_ERROR_BYTES,
        CONTROL_MESSAGE_BYTES,
        DEFAULT_PREFIX,
        PREFIX_ENV,
    );
    let out = Command::new(&python)
        .args(["-c", &consts])
        .arg(bindings().join("python"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
