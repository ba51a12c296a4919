//! One child process's plumbing: its config in a sealed memfd, inherited across exec and
//! tied to the supervisor's life; what its stderr said (to explain its death); and a
//! service binary's own `--check` of a config, run before anything starts.

// memfd_create, fcntl seals and the pre-exec hook.
#![allow(unsafe_code)]

use anyhow::{Context, Result, bail};
use dmloc_config::Config;
use std::collections::VecDeque;
use std::io::Write;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// How long an exit waits for the rest of the child's stderr.
pub const STDERR_DRAIN: Duration = Duration::from_millis(500);

/// What a child wrote on stderr, kept to explain its death: a panic (the line after
/// "panicked at" holds the message), the last error it logged (`ERROR` through tracing,
/// `error:` from the exit path or the command-line parser), and its last lines.
#[derive(Debug, Default)]
pub struct StderrTail {
    lines: VecDeque<String>,
    panic: Option<String>,
    /// A panic header was seen; its message is on the next line.
    panic_pending: bool,
    error: Option<String>,
}

impl StderrTail {
    const LINES: usize = 4;

    /// Takes one stderr line: notes a panic (and its message on the following line) or an
    /// error line, and keeps the line among the last few unless it is blank or the
    /// `RUST_BACKTRACE` hint.
    pub fn push(&mut self, line: &str) {
        let line = line.trim_end();
        if self.panic_pending {
            self.panic_pending = false;
            if let Some(p) = &mut self.panic {
                p.push_str(": ");
                p.push_str(line.trim());
            }
        }
        if let Some(k) = line.find("' panicked at ")
            && line.starts_with("thread '")
        {
            let at = line[k + "' panicked at ".len()..].trim();
            // Since Rust 1.73 the message follows on its own line.
            self.panic_pending = at.ends_with(':');
            self.panic = Some(format!("panicked at {}", at.trim_end_matches(':')));
        } else if let Some((_, msg)) = line.split_once(" ERROR ") {
            self.error = Some(msg.trim().to_owned());
        } else if let Some(msg) = line.strip_prefix("error: ")
            && self.error.is_none()
        {
            self.error = Some(msg.trim().to_owned());
        }
        if line.trim().is_empty() || line.starts_with("note: run with `RUST_BACKTRACE") {
            return;
        }
        if self.lines.len() == Self::LINES {
            self.lines.pop_front();
        }
        self.lines.push_back(line.to_owned());
    }

    /// The best explanation the child gave, if any.
    pub fn summary(&self) -> Option<String> {
        self.panic
            .clone()
            .or_else(|| self.error.clone())
            .or_else(|| {
                (!self.lines.is_empty())
                    .then(|| self.lines.iter().cloned().collect::<Vec<_>>().join(" | "))
            })
    }
}

/// The effective config for the children in a sealed memfd: nothing on disk to read,
/// change or leave behind; a child reads it through `/proc/self/fd/N`, which it
/// inherits (the descriptor is close-on-exec in the supervisor and cleared only in a
/// child between fork and exec).
pub fn config_memfd(text: &str) -> Result<OwnedFd> {
    let name = c"dmloc-config";
    // SAFETY: a valid NUL-terminated name; the flags are plain bits.
    let raw =
        unsafe { libc::memfd_create(name.as_ptr(), libc::MFD_CLOEXEC | libc::MFD_ALLOW_SEALING) };
    if raw < 0 {
        return Err(std::io::Error::last_os_error())
            .context("memfd_create for the children's config");
    }
    // SAFETY: memfd_create returned a new descriptor that nothing else owns.
    let fd = unsafe { OwnedFd::from_raw_fd(raw) };
    let mut file = std::fs::File::from(fd);
    file.write_all(text.as_bytes())
        .context("writing the children's config")?;
    let seals = libc::F_SEAL_SEAL | libc::F_SEAL_SHRINK | libc::F_SEAL_GROW | libc::F_SEAL_WRITE;
    // SAFETY: fcntl on a descriptor this function owns.
    if unsafe { libc::fcntl(file.as_raw_fd(), libc::F_ADD_SEALS, seals) } < 0 {
        return Err(std::io::Error::last_os_error()).context("sealing the children's config");
    }
    Ok(OwnedFd::from(file))
}

/// The config text every child reads: `cfg` with its relative paths made absolute
/// against the supervisor's working directory (a descriptor has no directory of its own).
pub fn child_config_text(cfg: &Config) -> Result<String> {
    let mut cfg = cfg.clone();
    cfg.absolute_paths(&std::env::current_dir().context("the working directory")?);
    toml::to_string_pretty(&cfg).context("serialising the effective config")
}

/// Makes `cmd`'s child inherit `config_fd` (close-on-exec everywhere else) and receive
/// SIGTERM when the supervisor dies: a child must not outlive a supervisor that was
/// SIGKILLed, nothing would stop it.
pub fn inherit_config_and_die_with_parent(cmd: &mut Command, config_fd: RawFd) {
    use std::os::unix::process::CommandExt;
    // SAFETY: getpid has no preconditions.
    let parent = unsafe { libc::getpid() };
    // SAFETY: the hook calls only prctl, getppid, fcntl and _exit, which are
    // async-signal-safe, and touches only the child's own state.
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // The supervisor may have died between fork and prctl.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            // The config descriptor survives the exec in this child only.
            if libc::fcntl(config_fd, libc::F_SETFD, 0) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// Runs `bin --check` on the children's config: the service loads what it would load at
/// its start (the model, the source) and exits, without touching shared memory. So the
/// preflight checks exactly what the service will refuse, with the service's own code,
/// and the vehicle's binary links none of it. The error is the service's own line.
pub fn check_in_child(bin: &Path, service: &str, config_text: &str) -> Result<()> {
    let fd = config_memfd(config_text)?;
    let mut cmd = Command::new(bin);
    cmd.arg("--check")
        .arg("--config")
        .arg(format!("/proc/self/fd/{}", fd.as_raw_fd()))
        .env("DMLOC_LOG", "error")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    inherit_config_and_die_with_parent(&mut cmd, fd.as_raw_fd());
    let out = cmd
        .output()
        .with_context(|| format!("running {} --check", bin.display()))?;
    if out.status.success() {
        return Ok(());
    }
    let text = String::from_utf8_lossy(&out.stderr);
    let mut tail = StderrTail::default();
    text.lines().for_each(|l| tail.push(l));
    let why = tail
        .summary()
        .unwrap_or_else(|| format!("exited with {}", out.status));
    bail!("{service} refuses this config: {why}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_last_error_is_the_panic_or_the_error_or_the_last_lines() {
        let mut t = StderrTail::default();
        assert_eq!(t.summary(), None);
        t.push("2026-01-01T00:00:00.000000Z  INFO dmloc_markov_grid: markov-grid ready");
        t.push("thread 'main' panicked at services/grid/src/main.rs:10:5:");
        t.push("attempt to add with overflow");
        t.push("note: run with `RUST_BACKTRACE=1` environment variable to display a backtrace");
        assert_eq!(
            t.summary().as_deref(),
            Some("panicked at services/grid/src/main.rs:10:5: attempt to add with overflow")
        );

        let mut t = StderrTail::default();
        t.push("2026-01-01T00:00:00.000000Z ERROR dmloc_runtime: config file x: bad");
        t.push("error: config file x: bad");
        assert_eq!(
            t.summary().as_deref(),
            Some("dmloc_runtime: config file x: bad")
        );

        // A command-line error from clap.
        let mut t = StderrTail::default();
        t.push("error: unexpected argument '--bogus' found");
        t.push("");
        t.push("Usage: dmloc-markov-grid [OPTIONS]");
        assert_eq!(
            t.summary().as_deref(),
            Some("unexpected argument '--bogus' found")
        );

        // Nothing recognisable: the last lines.
        let mut t = StderrTail::default();
        for k in 0..10 {
            t.push(&format!("line {k}"));
        }
        assert_eq!(
            t.summary().as_deref(),
            Some("line 6 | line 7 | line 8 | line 9")
        );
    }

    #[test]
    fn the_children_config_is_a_sealed_memfd() {
        let fd = config_memfd("[map]\ncell_m = 0.5\n").unwrap();
        let path = format!("/proc/self/fd/{}", fd.as_raw_fd());
        let text = dmloc_config::read_limited(Path::new(&path), 1 << 20).unwrap();
        assert_eq!(text, "[map]\ncell_m = 0.5\n");
        // Sealed: no one (not a child either) can change it.
        let mut f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        assert!(f.write_all(b"x").is_err());
        // SAFETY: fcntl on a descriptor this test owns.
        let flags = unsafe { libc::fcntl(fd.as_raw_fd(), libc::F_GETFD) };
        assert_eq!(flags & libc::FD_CLOEXEC, libc::FD_CLOEXEC);
    }
}
