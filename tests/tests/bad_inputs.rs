//! The bad-input corpus (`tests/fixtures/bad_inputs.toml`): every case runs a real dmloc
//! binary on a malformed config, command line, trajectory, dataset, model card or pose
//! file, and must finish within a generous timeout without a panic or a signal, with the
//! expected exit status and an error that names the field, file or flag.

// kill(2) and friends on the processes these tests spawn.
#![allow(unsafe_code)]

use dmloc_tests::{bin, unique_prefix, workspace_root};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// A case hangs when it runs longer than this (a model load is well under a second).
const CASE_TIMEOUT: Duration = Duration::from_secs(90);
/// Cases run this many at a time.
const PARALLEL: usize = 4;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Corpus {
    case: Vec<Case>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    #[serde(default = "default_bin")]
    bin: String,
    args: Vec<String>,
    /// Expected exit status; absent: any failure (not 0, not a panic's 101).
    status: Option<i32>,
    stderr: Vec<String>,
    #[serde(default)]
    files: BTreeMap<String, String>,
    #[serde(default)]
    raw: BTreeMap<String, Vec<u8>>,
    #[serde(default)]
    fifos: Vec<String>,
    #[serde(default)]
    dirs: Vec<String>,
    #[serde(default)]
    links: BTreeMap<String, String>,
    #[serde(default)]
    big: BTreeMap<String, u64>,
    #[serde(default)]
    remove: Vec<String>,
    #[serde(default)]
    copy_model: bool,
    #[serde(default)]
    card_edit: BTreeMap<String, serde_json::Value>,
    #[serde(default)]
    dataset: bool,
    small_png: Option<String>,
    #[serde(default)]
    env: BTreeMap<String, String>,
    term_after_s: Option<f64>,
}

fn default_bin() -> String {
    "dmloc".into()
}

/// What went wrong with a case, by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Finding {
    Panic,
    Signal,
    Hang,
    Status,
    Unclear,
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo only creates a file.
    let rc = unsafe { libc::mkfifo(c.as_ptr(), 0o600) };
    assert_eq!(rc, 0, "mkfifo {path:?}");
}

fn write_png(path: &Path, w: u32, h: u32) {
    image::RgbImage::from_pixel(w, h, image::Rgb([90, 90, 90]))
        .save(path)
        .unwrap();
}

/// A one-frame replay dataset that `dmloc-ingest` accepts as it is.
fn write_dataset(ds: &Path) {
    std::fs::create_dir_all(ds.join("frames")).unwrap();
    write_png(&ds.join("frames/000000.png"), 128, 96);
    std::fs::write(
        ds.join("frames.csv"),
        "seq,stamp_ns,file\n0,0,frames/000000.png\n",
    )
    .unwrap();
    let tum = "0 40 40 0 0 0 0 1\n0.1 40.1 40 0 0 0 0 1\n";
    std::fs::write(ds.join("groundtruth.tum"), tum).unwrap();
    std::fs::write(ds.join("odometry.tum"), tum).unwrap();
    std::fs::write(
        ds.join("map.toml"),
        "origin_m = [0.0, 0.0]\ncell_m = 0.5\nsize_cells = [160, 160]\nextent_m = [80.0, 80.0]\n",
    )
    .unwrap();
}

/// Sets `dotted.key` in a JSON object.
fn set_json(v: &mut serde_json::Value, key: &str, to: serde_json::Value) {
    let mut at = v;
    let parts: Vec<&str> = key.split('.').collect();
    for p in &parts[..parts.len() - 1] {
        at = &mut at[*p];
    }
    at[parts[parts.len() - 1]] = to;
}

/// Builds the case's directory and runs it; `None` when it behaved.
fn run_case(c: &Case, dir: &Path, model: &Path) -> Option<(Finding, String)> {
    let subst = |s: &str| {
        s.replace("{dir}", &dir.to_string_lossy())
            .replace("{model}", &model.to_string_lossy())
    };
    if c.dataset {
        write_dataset(&dir.join("ds"));
    }
    if c.copy_model {
        std::fs::copy(model, dir.join("m.safetensors")).unwrap();
        std::fs::copy(model.with_extension("card.json"), dir.join("m.card.json")).unwrap();
    }
    if !c.card_edit.is_empty() {
        let p = dir.join("m.card.json");
        let mut card: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        for (k, v) in &c.card_edit {
            set_json(&mut card, k, v.clone());
        }
        std::fs::write(&p, serde_json::to_string_pretty(&card).unwrap()).unwrap();
    }
    let under = |name: &str| {
        let p = dir.join(name);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        p
    };
    for r in &c.remove {
        let p = dir.join(r);
        if p.is_dir() {
            std::fs::remove_dir_all(&p).unwrap();
        } else {
            std::fs::remove_file(&p).unwrap();
        }
    }
    for (name, text) in &c.files {
        std::fs::write(under(name), subst(text)).unwrap();
    }
    for (name, bytes) in &c.raw {
        std::fs::write(under(name), bytes).unwrap();
    }
    for (name, len) in &c.big {
        std::fs::File::create(under(name))
            .unwrap()
            .set_len(*len)
            .unwrap();
    }
    for name in &c.fifos {
        mkfifo(&under(name));
    }
    for name in &c.dirs {
        std::fs::create_dir_all(under(name)).unwrap();
    }
    for (name, target) in &c.links {
        std::os::unix::fs::symlink(subst(target), under(name)).unwrap();
    }
    if let Some(p) = &c.small_png {
        write_png(&under(p), 16, 8);
    }
    let (out_path, err_path) = (dir.join(".stdout"), dir.join(".stderr"));
    let mut cmd = Command::new(bin(&c.bin));
    cmd.current_dir(workspace_root())
        .args(c.args.iter().map(|a| subst(a)))
        .env("DMLOC_PREFIX", unique_prefix("bad"))
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap());
    for (k, v) in &c.env {
        cmd.env(k, subst(v));
    }
    let started = Instant::now();
    let mut child = cmd.spawn().unwrap();
    let mut termed = false;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        let t = started.elapsed();
        if !termed && c.term_after_s.is_some_and(|s| t.as_secs_f64() >= s) {
            // SAFETY: kill on the PID of a child this test started and has not reaped.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            termed = true;
        }
        if t > CASE_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            return Some((
                Finding::Hang,
                format!("still running after {CASE_TIMEOUT:?}"),
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    let tail = || {
        let s = stderr.trim();
        let start = s.len().saturating_sub(600);
        let start = (start..s.len())
            .find(|&i| s.is_char_boundary(i))
            .unwrap_or(0);
        s[start..].to_string()
    };
    use std::os::unix::process::ExitStatusExt;
    if let Some(sig) = status.signal() {
        return Some((
            Finding::Signal,
            format!("killed by signal {sig}: {}", tail()),
        ));
    }
    let code = status.code().unwrap_or(-1);
    if code == 101 || stderr.contains("panicked at") {
        return Some((Finding::Panic, tail()));
    }
    let status_ok = match c.status {
        Some(s) => code == s,
        None => code != 0,
    };
    if !status_ok {
        return Some((
            Finding::Status,
            format!("exit status {code}, expected {:?}: {}", c.status, tail()),
        ));
    }
    let missing: Vec<String> = c
        .stderr
        .iter()
        .map(|s| subst(s))
        .filter(|s| !stderr.contains(s.as_str()))
        .collect();
    if !missing.is_empty() {
        return Some((
            Finding::Unclear,
            format!("the error does not contain {missing:?}: {}", tail()),
        ));
    }
    None
}

fn load_corpus() -> Corpus {
    let path = workspace_root().join("tests/fixtures/bad_inputs.toml");
    toml::from_str(&std::fs::read_to_string(&path).unwrap())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn the_corpus_is_large_and_its_names_unique() {
    let corpus = load_corpus();
    assert!(corpus.case.len() >= 100, "{} cases", corpus.case.len());
    let mut names = std::collections::HashSet::new();
    for c in &corpus.case {
        assert!(names.insert(&c.name), "two cases named {}", c.name);
    }
}

#[test]
fn every_bad_input_gets_a_named_error_without_panic_or_hang() {
    let corpus = load_corpus();
    // Only `DMLOC_CASE=substring` cases, for working on a few.
    let only = std::env::var("DMLOC_CASE").ok();
    let cases: Vec<&Case> = corpus
        .case
        .iter()
        .filter(|c| only.as_ref().is_none_or(|o| c.name.contains(o.as_str())))
        .collect();
    let root = tempfile::tempdir().unwrap();
    // The committed model and its card, copied once: cases point configs at the copy.
    let model_dir = root.path().join("model");
    std::fs::create_dir_all(&model_dir).unwrap();
    let model: PathBuf = model_dir.join("heatmap.safetensors");
    for f in ["heatmap.safetensors", "heatmap.card.json"] {
        std::fs::copy(workspace_root().join("models").join(f), model_dir.join(f)).unwrap();
    }
    let next = AtomicUsize::new(0);
    let findings = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..PARALLEL {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(c) = cases.get(k) else { break };
                    let dir = root.path().join(format!("case{k:03}"));
                    std::fs::create_dir_all(&dir).unwrap();
                    if let Some((kind, why)) = run_case(c, &dir, &model) {
                        findings.lock().unwrap().push((kind, c.name.clone(), why));
                    }
                }
            });
        }
    });
    let mut findings = findings.into_inner().unwrap();
    findings.sort();
    let count = |k: Finding| findings.iter().filter(|f| f.0 == k).count();
    let summary = format!(
        "bad inputs: {} cases, {} panics, {} aborts/signals, {} hangs, {} wrong exit status, {} unclear errors",
        cases.len(),
        count(Finding::Panic),
        count(Finding::Signal),
        count(Finding::Hang),
        count(Finding::Status),
        count(Finding::Unclear),
    );
    eprintln!("{summary}");
    for (kind, name, why) in &findings {
        eprintln!("  {kind:?} {name}: {why}");
    }
    assert!(findings.is_empty(), "{summary}");
}
