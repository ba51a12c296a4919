//! `dmloc bench transport`: one-way latency of a camera frame between two processes,
//! through iceoryx2 zero-copy shared memory and copied through a Unix domain socket with
//! postcard, in one run.
//!
//! The services exchange frames over iceoryx2 on the premise that this is much cheaper
//! than the obvious alternative; this bench puts a number on it at the dataset's frame size
//! and at VGA. The parent process sends, a child started from the same binary receives.
//!
//! Latency is one-way on `SystemTime` (CLOCK_REALTIME, shared by every process on the
//! host): the sender stamps a frame before it loans or allocates the buffer and writes the
//! pixels, the receiver reads the clock after it has validated the header and summed every
//! payload byte. Both transports do the same pixel write, validation and sum, so the
//! difference is the transport alone (shared memory versus serialise, two copies through
//! the kernel, deserialise); a reference row times the pixel write and sum alone, in one
//! process, to show how much of either latency is not transport. The receiver acknowledges
//! each frame on the socket's return direction, off the clock, and the next frame leaves at
//! least `--interval-us` after the previous one: no queue builds up (the frames topic keeps
//! only 2 samples and drops the oldest) and each frame meets a receiver asleep in its wait,
//! as a camera's would. Frames of the two transports alternate, so background load on the
//! machine hits both alike.

use anyhow::{Context, Result, bail, ensure};
use clap::{Args, ValueEnum};
use dmloc_msgs::iceoryx2::port::subscriber::Subscriber;
use dmloc_msgs::iceoryx2::prelude::*;
use dmloc_msgs::{
    FrameHeader, Header, PixelFormat, Topic, Topics, create_node, open_events, open_frames,
};
use serde::{Deserialize, Serialize};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Frame sizes measured, in this order: the dataset's camera and VGA, both RGB8.
const SIZES: [(u32, u32); 2] = [(128, 96), (640, 480)];

/// How long either side waits for the other before giving up (a dead peer, a lost frame).
const IO_TIMEOUT: Duration = Duration::from_secs(10);

/// Acknowledgement: sequence number, receive time (ns since the epoch), payload sum.
const ACK_BYTES: usize = 24;

#[derive(Args, Debug)]
pub struct TransportArgs {
    /// Measured frames per transport and frame size.
    #[arg(long, default_value_t = 2000, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1_000_000))]
    samples: usize,
    /// Unmeasured frames per transport and size sent first (page faults, caches, wake-up paths).
    #[arg(long, default_value_t = 100, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=1_000_000))]
    warmup: usize,
    /// Least time between two sends, µs.
    #[arg(long, default_value_t = 1000, allow_hyphen_values = true,
          value_parser = clap::builder::RangedU64ValueParser::<u64>::new().range(0..=1_000_000))]
    interval_us: u64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Which side this process is; set only on the child the bench starts.
    #[arg(long, value_enum, hide = true)]
    role: Option<Role>,
    /// The parent's socket (child only).
    #[arg(long, hide = true)]
    socket: Option<PathBuf>,
    /// The parent's iceoryx2 topic prefix (child only).
    #[arg(long, hide = true)]
    prefix: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Role {
    Receiver,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Transport {
    Iceoryx2,
    Socket,
}

/// A frame on the socket: the fields of [`FrameHeader`] and the pixels.
#[derive(Serialize, Deserialize, Default)]
struct WireFrame {
    layout_version: u32,
    seq: u64,
    stamp_ns: u64,
    width: u32,
    height: u32,
    stride_bytes: u32,
    pixel_format: u32,
    camera_id: u32,
    /// As bytes, not a sequence of u8: the same postcard encoding, but one copy instead of
    /// a serde call per pixel, which would measure serde rather than the transport.
    #[serde(with = "bytes")]
    pixels: Vec<u8>,
}

mod bytes {
    use serde::de::{Error, SeqAccess, Visitor};
    use serde::{Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("bytes")
            }
            fn visit_bytes<E: Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<u8>, A::Error> {
                let mut v = Vec::with_capacity(seq.size_hint().unwrap_or(0));
                while let Some(b) = seq.next_element()? {
                    v.push(b);
                }
                Ok(v)
            }
        }
        d.deserialize_byte_buf(V)
    }
}

pub fn run(args: &TransportArgs) -> Result<()> {
    match args.role {
        Some(Role::Receiver) => receiver(args),
        None => sender(args),
    }
}

fn frame_bytes((w, h): (u32, u32)) -> usize {
    FrameHeader::packed(Header::default(), w, h, PixelFormat::Rgb8, 0).payload_len()
}

/// The test pattern; depends on `seq` so that a stale frame would fail the checksum.
fn pixel(k: usize, seq: u64) -> u8 {
    (k as u8).wrapping_mul(31).wrapping_add(seq as u8)
}

/// The pattern of frame `seq`, capturing `seq` by value: a closure borrowing the loop's
/// counter reloads it per pixel and does not vectorise.
fn pattern(seq: u64) -> impl Fn(usize) -> u8 + Copy {
    move |k| pixel(k, seq)
}

/// What both receivers do with the payload: read every byte.
fn checksum(payload: &[u8]) -> u64 {
    // Sums of 256 bytes fit a u16 (256 × 255), and u16 lanes vectorise well; a plain u64
    // sum is 5× slower and would bury the transport under the checksum.
    payload
        .chunks(256)
        .map(|c| u64::from(c.iter().map(|&b| u16::from(b)).sum::<u16>()))
        .sum()
}

fn now_ns() -> Result<u64> {
    let since = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .context("the system clock is before 1970")?;
    u64::try_from(since.as_nanos()).context("the system clock is past 2554")
}

// ---------------------------------------------------------------- parent: the sender

/// The receiver process; killed and reaped on drop unless it exited cleanly.
struct ChildGuard {
    child: Child,
    clean: bool,
}

impl ChildGuard {
    /// Waits for a clean exit (the receiver stops after the last frame).
    fn finish(&mut self) -> Result<()> {
        let deadline = Instant::now() + IO_TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().context("waiting for the receiver")? {
                ensure!(status.success(), "the receiver process failed: {status}");
                self.clean = true;
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!("the receiver did not exit after the last frame");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.clean {
            return;
        }
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
        // A receiver that died or was killed leaves its node's shared memory behind.
        let _ = dmloc_msgs::cleanup_dead_nodes(&dmloc_msgs::default_config());
    }
}

/// The socket file, removed on drop.
struct SocketFile(PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn accept(listener: &UnixListener, child: &mut ChildGuard) -> Result<UnixStream> {
    listener
        .set_nonblocking(true)
        .context("making the socket listener non-blocking")?;
    let deadline = Instant::now() + IO_TIMEOUT;
    loop {
        match listener.accept() {
            Ok((stream, _)) => {
                stream
                    .set_nonblocking(false)
                    .context("making the receiver's connection blocking")?;
                return Ok(stream);
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {}
            Err(e) => return Err(e).context("accepting the receiver's connection"),
        }
        if let Some(status) = child.child.try_wait().context("polling the receiver")? {
            bail!("the receiver exited before connecting: {status}");
        }
        if Instant::now() > deadline {
            bail!("the receiver did not connect within {IO_TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Latencies of one frame size, µs, measured frames only.
struct SizeRun {
    size: (u32, u32),
    iceoryx2: Vec<f64>,
    socket: Vec<f64>,
    /// The pixel write and the sum alone, in this process: the part of either latency
    /// that is not transport.
    local: Vec<f64>,
}

fn sender(args: &TransportArgs) -> Result<()> {
    ensure!(args.samples > 0, "--samples must be at least 1");
    let pid = std::process::id();
    let prefix = format!("dmloc-bench-transport-{pid}");
    let max_bytes = SIZES.iter().map(|&s| frame_bytes(s)).max().unwrap_or(0);

    // Services first, so that the receiver only opens what exists.
    let topics = Topics::new(prefix.clone()).context("naming the bench's topics")?;
    let node = create_node("dmloc-bench-transport-tx").context("creating the sender's node")?;
    let frames = open_frames(&node, &topics, max_bytes).context("opening the frames topic")?;
    let publisher = frames.publisher().context("creating the frame publisher")?;
    let events = open_events(&node, &topics, Topic::Frames).context("opening frame events")?;
    let notifier = events.notifier().context("creating the frame notifier")?;

    let path = std::env::temp_dir().join(format!("dmloc-bench-transport-{pid}.sock"));
    // Only a dead process with the same pid can have left this behind.
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path)
        .with_context(|| format!("binding the socket {}", path.display()))?;
    let _socket_file = SocketFile(path.clone());

    let exe = std::env::current_exe().context("locating the dmloc executable")?;
    let child = Command::new(&exe)
        .args(["bench", "transport", "--role", "receiver", "--socket"])
        .arg(&path)
        .args(["--prefix", &prefix])
        .args(["--samples", &args.samples.to_string()])
        .args(["--warmup", &args.warmup.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting the receiver {}", exe.display()))?;
    let mut child = ChildGuard {
        child,
        clean: false,
    };

    let mut stream = accept(&listener, &mut child)?;
    set_timeouts(&stream)?;
    let mut ready = [0u8; 1];
    stream
        .read_exact(&mut ready)
        .context("waiting for the receiver to subscribe")?;

    let interval = Duration::from_micros(args.interval_us);
    let total = args.warmup + args.samples;
    let mut seq = 0u64;
    let mut wire = WireFrame::default();
    let mut due = Instant::now();
    let mut runs = Vec::with_capacity(SIZES.len());
    for size in SIZES {
        let (w, h) = size;
        let n = frame_bytes(size);
        let mut run = SizeRun {
            size,
            iceoryx2: Vec::with_capacity(args.samples),
            socket: Vec::with_capacity(args.samples),
            local: Vec::with_capacity(args.samples),
        };
        let mut local = Vec::with_capacity(n);
        for i in 0..total {
            // The reference, paced like the frames so that it meets the same idle CPU.
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let started = Instant::now();
            local.clear();
            local.extend((0..n).map(pattern(seq)));
            let sum = std::hint::black_box(checksum(std::hint::black_box(&local)));
            let us = started.elapsed().as_secs_f64() * 1e6;
            ensure!(sum > 0, "empty frame");
            if i >= args.warmup {
                run.local.push(us);
            }
            due = started + interval;
            for transport in [Transport::Iceoryx2, Transport::Socket] {
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                let started = Instant::now();
                let stamp_ns = now_ns()?;
                let header = Header::new(seq, stamp_ns);
                match transport {
                    Transport::Iceoryx2 => {
                        let mut sample = publisher
                            .loan_slice_uninit(n)
                            .with_context(|| format!("loaning a {n}-byte frame"))?;
                        *sample.user_header_mut() =
                            FrameHeader::packed(header, w, h, PixelFormat::Rgb8, 0);
                        let sample = sample.write_from_fn(pattern(seq));
                        sample.send().context("publishing a frame")?;
                        notifier.notify().context("waking the frame subscriber")?;
                    }
                    Transport::Socket => {
                        let fh = FrameHeader::packed(header, w, h, PixelFormat::Rgb8, 0);
                        wire.layout_version = header.layout_version;
                        wire.seq = seq;
                        wire.stamp_ns = stamp_ns;
                        wire.width = fh.width;
                        wire.height = fh.height;
                        wire.stride_bytes = fh.stride_bytes;
                        wire.pixel_format = fh.pixel_format;
                        wire.camera_id = fh.camera_id;
                        wire.pixels.clear();
                        wire.pixels.extend((0..n).map(pattern(seq)));
                        // Length prefix and body in one write, so the receiver wakes once.
                        let mut buf = Vec::with_capacity(n + 64);
                        buf.extend_from_slice(&[0; 4]);
                        let mut buf =
                            postcard::to_extend(&wire, buf).context("serialising a frame")?;
                        let len = u32::try_from(buf.len() - 4).context("frame too large")?;
                        buf[..4].copy_from_slice(&len.to_le_bytes());
                        stream
                            .write_all(&buf)
                            .context("writing a frame to the socket")?;
                    }
                }
                let (ack_seq, recv_ns, sum) = read_ack(&mut stream)
                    .with_context(|| format!("waiting for the receiver to get frame {seq}"))?;
                ensure!(
                    ack_seq == seq,
                    "the receiver acknowledged frame {ack_seq}, expected {seq}"
                );
                let expected: u64 = (0..n).map(pattern(seq)).map(u64::from).sum();
                ensure!(
                    sum == expected,
                    "frame {seq} ({transport:?}) arrived corrupted: sum {sum}, expected {expected}"
                );
                if i >= args.warmup {
                    let us = (recv_ns as i128 - stamp_ns as i128) as f64 * 1e-3;
                    match transport {
                        Transport::Iceoryx2 => run.iceoryx2.push(us),
                        Transport::Socket => run.socket.push(us),
                    }
                }
                seq += 1;
                due = (started + interval).max(Instant::now());
            }
        }
        runs.push(run);
    }
    drop(stream);
    child.finish()?;
    report(args, &runs)
}

fn set_timeouts(stream: &UnixStream) -> Result<()> {
    stream
        .set_read_timeout(Some(IO_TIMEOUT))
        .context("setting the socket's read timeout")?;
    stream
        .set_write_timeout(Some(IO_TIMEOUT))
        .context("setting the socket's write timeout")
}

fn read_ack(stream: &mut UnixStream) -> Result<(u64, u64, u64)> {
    let mut ack = [0u8; ACK_BYTES];
    stream.read_exact(&mut ack).context("reading an ack")?;
    let word = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&ack[i * 8..i * 8 + 8]);
        u64::from_le_bytes(b)
    };
    Ok((word(0), word(1), word(2)))
}

// ---------------------------------------------------------------- child: the receiver

fn receiver(args: &TransportArgs) -> Result<()> {
    let path = args
        .socket
        .as_deref()
        .context("the receiver needs --socket")?;
    let prefix = args
        .prefix
        .as_deref()
        .context("the receiver needs --prefix")?;
    let mut stream = UnixStream::connect(path)
        .with_context(|| format!("connecting to the sender at {}", path.display()))?;
    set_timeouts(&stream)?;

    let topics = Topics::new(prefix).context("naming the bench's topics")?;
    let node = create_node("dmloc-bench-transport-rx").context("creating the receiver's node")?;
    let max_bytes = SIZES.iter().map(|&s| frame_bytes(s)).max().unwrap_or(0);
    let frames = open_frames(&node, &topics, max_bytes).context("opening the frames topic")?;
    let subscriber = frames
        .subscriber()
        .context("creating the frame subscriber")?;
    let events = open_events(&node, &topics, Topic::Frames).context("opening frame events")?;
    let listener = events.listener().context("creating the frame listener")?;
    let waitset = dmloc_runtime::waitset()?;
    let shm = ShmReceiver {
        waker: dmloc_runtime::Waker::attach(&waitset, &[&listener])?,
        subscriber: &subscriber,
    };

    stream
        .write_all(&[1])
        .context("telling the sender that the subscriber is ready")?;

    let total = args.warmup + args.samples;
    let mut seq = 0u64;
    let mut buf = Vec::new();
    for size in SIZES {
        let n = frame_bytes(size);
        for _ in 0..total {
            for transport in [Transport::Iceoryx2, Transport::Socket] {
                let (recv_ns, sum) = match transport {
                    Transport::Iceoryx2 => shm.receive(seq, n),
                    Transport::Socket => receive_socket(&mut stream, &mut buf, seq, n),
                }
                .with_context(|| format!("receiving frame {seq} ({transport:?})"))?;
                let mut ack = [0u8; ACK_BYTES];
                ack[..8].copy_from_slice(&seq.to_le_bytes());
                ack[8..16].copy_from_slice(&recv_ns.to_le_bytes());
                ack[16..].copy_from_slice(&sum.to_le_bytes());
                stream.write_all(&ack).context("acknowledging a frame")?;
                seq += 1;
            }
        }
    }
    Ok(())
}

struct ShmReceiver<'a> {
    waker: dmloc_runtime::Waker<'a>,
    subscriber: &'a Subscriber<ipc::Service, [u8], FrameHeader>,
}

impl ShmReceiver<'_> {
    /// Sleeps in the WaitSet until frame `seq` arrives; returns the receive time and the
    /// payload sum.
    fn receive(&self, seq: u64, n: usize) -> Result<(u64, u64)> {
        let deadline = Instant::now() + IO_TIMEOUT;
        loop {
            let remaining = deadline
                .checked_duration_since(Instant::now())
                .context("no frame arrived in time")?;
            if self.waker.wait(remaining)? == dmloc_runtime::Wake::Stop {
                bail!("interrupted");
            }
            while let Some(sample) = self.subscriber.receive().context("receiving a frame")? {
                let header = sample.user_header();
                let got = header.header.seq;
                if got < seq {
                    continue;
                }
                ensure!(got == seq, "got frame {got}: frames were lost");
                header
                    .validate(sample.payload().len())
                    .context("invalid frame")?;
                ensure!(sample.payload().len() == n, "wrong frame size");
                let sum = checksum(sample.payload());
                let recv_ns = now_ns()?;
                return Ok((recv_ns, sum));
            }
        }
    }
}

/// Reads one length-prefixed postcard frame; returns the receive time and the payload sum.
fn receive_socket(
    stream: &mut UnixStream,
    buf: &mut Vec<u8>,
    seq: u64,
    n: usize,
) -> Result<(u64, u64)> {
    let mut len = [0u8; 4];
    stream
        .read_exact(&mut len)
        .context("reading the length prefix")?;
    let len = u32::from_le_bytes(len) as usize;
    ensure!(
        len <= n + 64,
        "frame of {len} bytes announced, expected about {n}"
    );
    buf.resize(len, 0);
    stream.read_exact(buf).context("reading the frame")?;
    let frame: WireFrame = postcard::from_bytes(buf).context("deserialising the frame")?;
    let mut header = Header::new(frame.seq, frame.stamp_ns);
    header.layout_version = frame.layout_version;
    let fh = FrameHeader {
        header,
        width: frame.width,
        height: frame.height,
        stride_bytes: frame.stride_bytes,
        pixel_format: frame.pixel_format,
        camera_id: frame.camera_id,
        camera_count: 1,
    };
    ensure!(frame.seq == seq, "got frame {}, expected {seq}", frame.seq);
    fh.validate(frame.pixels.len()).context("invalid frame")?;
    ensure!(frame.pixels.len() == n, "wrong frame size");
    let sum = checksum(&frame.pixels);
    let recv_ns = now_ns()?;
    Ok((recv_ns, sum))
}

// ---------------------------------------------------------------- report

struct Stats {
    p50: f64,
    p99: f64,
    mean: f64,
    min: f64,
    max: f64,
}

impl Stats {
    fn of(v: &[f64]) -> Self {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        // Nearest rank.
        let pick = |p: f64| {
            let rank = (p * s.len() as f64).ceil() as usize;
            s.get(rank.clamp(1, s.len().max(1)) - 1)
                .copied()
                .unwrap_or(f64::NAN)
        };
        Self {
            p50: pick(0.50),
            p99: pick(0.99),
            mean: s.iter().sum::<f64>() / s.len().max(1) as f64,
            min: s.first().copied().unwrap_or(f64::NAN),
            max: s.last().copied().unwrap_or(f64::NAN),
        }
    }

    fn json(&self) -> serde_json::Value {
        serde_json::json!({"p50_us": self.p50, "p99_us": self.p99, "mean_us": self.mean,
            "min_us": self.min, "max_us": self.max})
    }
}

const METHOD: &str = "one-way: SystemTime (CLOCK_REALTIME) stamped by the sender before \
    the buffer and pixel write, read by the receiver after validating and summing the payload";

fn report(args: &TransportArgs, runs: &[SizeRun]) -> Result<()> {
    let stats: Vec<_> = runs
        .iter()
        .map(|r| {
            let local = Stats::of(&r.local);
            (r, Stats::of(&r.iceoryx2), Stats::of(&r.socket), local)
        })
        .collect();
    if args.json {
        let sizes: Vec<_> = stats
            .iter()
            .map(|(r, shm, sock, local)| {
                serde_json::json!({"width": r.size.0, "height": r.size.1, "format": "rgb8",
                    "bytes": frame_bytes(r.size),
                    "iceoryx2": shm.json(), "socket_postcard": sock.json(),
                    "pixel_write_and_sum_only": local.json(),
                    "ratio_socket_over_iceoryx2": {"p50": sock.p50 / shm.p50, "p99": sock.p99 / shm.p99}})
            })
            .collect();
        let out = serde_json::json!({"method": METHOD, "samples": args.samples,
            "warmup": args.warmup, "interval_us": args.interval_us, "sizes": sizes});
        println!(
            "{}",
            serde_json::to_string(&out).context("encoding the JSON report")?
        );
        return Ok(());
    }
    println!("dmloc bench transport — frame latency between two processes");
    println!("{METHOD}");
    println!(
        "{} frames per transport and size after {} warm-up, alternating transports, ≥ {} µs apart",
        args.samples, args.warmup, args.interval_us
    );
    println!();
    println!(
        "{:<16} {:>9}  {:<24} {:>9} {:>9} {:>9}",
        "frame", "bytes", "transport", "p50 µs", "p99 µs", "mean µs"
    );
    for (r, shm, sock, local) in &stats {
        let frame = format!("{}x{} RGB8", r.size.0, r.size.1);
        let bytes = thousands(frame_bytes(r.size));
        println!(
            "{frame:<16} {bytes:>9}  {:<24} {:>9.1} {:>9.1} {:>9.1}",
            "iceoryx2 zero-copy", shm.p50, shm.p99, shm.mean
        );
        println!(
            "{:<16} {:>9}  {:<24} {:>9.1} {:>9.1} {:>9.1}",
            "", "", "unix socket + postcard", sock.p50, sock.p99, sock.mean
        );
        println!(
            "{:<16} {:>9}  {:<24} {:>8.1}x {:>8.1}x",
            "",
            "",
            "ratio socket/iceoryx2",
            sock.p50 / shm.p50,
            sock.p99 / shm.p99
        );
        println!(
            "{:<16} {:>9}  {:<24} {:>9.1} {:>9.1} {:>9.1}",
            "", "", "(pixel write + sum only)", local.p50, local.p99, local.mean
        );
    }
    Ok(())
}

/// `921600` → `921,600`.
fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}
