//! Reading the files a process is pointed at (config, model cards, pose files) without
//! trusting them: only regular files, never more than a stated size, and never blocking
//! on a FIFO or a device.

// getrandom(2) for unpredictable temporary names (and mkfifo in the tests).
#![allow(unsafe_code)]

use std::io::{self, Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

/// The largest config file read (a full config is a few KiB).
pub const CONFIG_MAX_BYTES: u64 = 1 << 20;

/// Reads a regular file of at most `max_bytes` bytes. A FIFO, a device, a directory or a
/// larger file is refused with an error that says which; opening never blocks.
pub fn read_bytes_limited(path: &Path, max_bytes: u64) -> io::Result<Vec<u8>> {
    // O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer.
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "not a regular file",
        ));
    }
    if meta.len() > max_bytes {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{} bytes, over the limit of {max_bytes}", meta.len()),
        ));
    }
    let mut out = Vec::with_capacity(meta.len() as usize);
    file.take(max_bytes + 1).read_to_end(&mut out)?;
    if out.len() as u64 > max_bytes {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("grew past the limit of {max_bytes} bytes while read"),
        ));
    }
    Ok(out)
}

/// [`read_bytes_limited`] as UTF-8 text.
pub fn read_limited(path: &Path, max_bytes: u64) -> io::Result<String> {
    String::from_utf8(read_bytes_limited(path, max_bytes)?)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "not UTF-8 text"))
}

/// Replaces the file at `path` with `bytes`, atomically, and only if it is a regular
/// file or absent: a symlink, directory, FIFO or device there is refused and left as it
/// is. The bytes go to a new file with a random name in the same directory (created
/// exclusively, without following links, mode 0600), are synced, then renamed over
/// `path`; a crash leaves either the old or the new content, never a mix.
pub fn write_replacing(path: &Path, bytes: &[u8]) -> io::Result<()> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if !m.file_type().is_file() => {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "exists and is not a regular file (a symlink, directory, FIFO or device): not replaced",
            ));
        }
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "names no file"))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    for _ in 0..16 {
        let tmp = dir.join(format!(
            ".{}.{:016x}.tmp",
            name.to_string_lossy(),
            random_u64()
        ));
        let mut file = match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&tmp)
        {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        };
        let written = file
            .write_all(bytes)
            .and_then(|()| file.sync_all())
            .and_then(|()| std::fs::rename(&tmp, path));
        if written.is_err() {
            let _ = std::fs::remove_file(&tmp);
        } else if let Ok(d) = std::fs::File::open(dir) {
            // The rename itself survives a power loss once the directory is synced.
            let _ = d.sync_all();
        }
        return written;
    }
    Err(io::Error::new(
        io::ErrorKind::AlreadyExists,
        "no free temporary name beside it",
    ))
}

/// 64 random bits from the kernel (or, should that fail, from the clock and the PID).
pub fn random_u64() -> u64 {
    let mut v = 0u64;
    // SAFETY: getrandom writes at most 8 bytes into the 8 bytes of `v`.
    let n = unsafe { libc::getrandom((&raw mut v).cast(), 8, libc::GRND_NONBLOCK) };
    if n == 8 {
        return v;
    }
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    t ^ (u64::from(std::process::id()) << 32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::FileTypeExt;

    #[test]
    fn refuses_what_is_not_a_small_regular_file() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.toml");
        std::fs::write(&f, "x = 1\n").unwrap();
        assert_eq!(read_limited(&f, 100).unwrap(), "x = 1\n");
        let e = read_limited(&f, 3).unwrap_err();
        assert!(e.to_string().contains("over the limit"), "{e}");
        let e = read_limited(dir.path(), 100).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let fifo = dir.path().join("fifo");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path; mkfifo only creates a file.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_limited(&fifo, 100).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let e = read_limited(Path::new("/dev/zero"), 100).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
    }

    /// The directory's entries other than `keep`: no temporary file is left behind.
    fn others(dir: &Path, keep: &[&str]) -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| !keep.contains(&n.as_str()))
            .collect()
    }

    #[test]
    fn only_a_regular_file_is_replaced() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        // Absent, then present: written, mode 0600, nothing else left.
        let f = d.join("last_pose");
        write_replacing(&f, b"one").unwrap();
        write_replacing(&f, b"two").unwrap();
        assert_eq!(std::fs::read(&f).unwrap(), b"two");
        let mode = std::fs::metadata(&f).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(others(d, &["last_pose"]), Vec::<String>::new());

        // A symlink is refused, and what it points at is untouched.
        let target = d.join("target");
        std::fs::write(&target, b"precious").unwrap();
        let link = d.join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let e = write_replacing(&link, b"x").unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        assert_eq!(std::fs::read(&target).unwrap(), b"precious");
        assert!(
            std::fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );

        // A FIFO (refused without blocking) and a directory.
        let fifo = d.join("fifo");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path; mkfifo only creates a file.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        assert!(write_replacing(&fifo, b"x").is_err());
        assert!(
            std::fs::symlink_metadata(&fifo)
                .unwrap()
                .file_type()
                .is_fifo()
        );
        let sub = d.join("sub");
        std::fs::create_dir(&sub).unwrap();
        assert!(write_replacing(&sub, b"x").is_err());
        assert!(sub.is_dir());
        // A device.
        assert!(write_replacing(Path::new("/dev/null"), b"x").is_err());
        assert_eq!(
            others(d, &["last_pose", "target", "link", "fifo", "sub"]),
            Vec::<String>::new()
        );
        // A missing directory is an error, not a panic.
        assert!(write_replacing(&d.join("no/such/dir/f"), b"x").is_err());
    }
}
