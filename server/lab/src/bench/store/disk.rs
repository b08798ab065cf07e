//! The disk's own durable-write rates, the anchors of every append figure, each of 4 KiB
//! writes to one file made durable one at a time:
//!
//! - **`fdatasync`**: an overwrite, then `fdatasync` — the disk's rate, what one synchronous
//!   writer cannot beat (a log that reuses preallocated, written space, as SQLite's WAL does
//!   once it has grown, pays this);
//! - **growing**: an append at the file's end, then `fdatasync` — which must also commit the
//!   file's new size through the file system's journal: what any log that grows its file on
//!   every durable append pays;
//! - **sled's flush**: what one durable append costs in sled 0.34's log as `strace` shows it
//!   (`docs/performance.md`): two appended writes, each waited for by `sync_file_range`, then
//!   the store's `fdatasync` — the most durable appends per second one writer can get from
//!   sled.

use std::os::unix::fs::FileExt as _;
use std::os::unix::io::AsRawFd as _;
use std::path::Path;
use std::time::Instant;

/// Durable writes per probe.
const N: u32 = 200;
/// Bytes of one write.
const BLOCK: usize = 4096;

/// The disk's durable-write rates, per second.
#[derive(Clone, Copy, Debug)]
pub(super) struct DiskRates {
    /// Overwrite + `fdatasync`.
    pub fdatasync: f64,
    /// Append + `fdatasync`.
    pub growing: f64,
    /// Two appends each waited by `sync_file_range`, then `fdatasync`: one sled flush.
    pub sled_flush: f64,
}

/// How one probe makes a write durable.
#[derive(Clone, Copy, PartialEq)]
enum Probe {
    Overwrite,
    Append,
    SledFlush,
}

impl DiskRates {
    /// The three rates, measured in `dir`.
    pub fn measure(dir: &Path) -> anyhow::Result<Self> {
        Ok(DiskRates {
            fdatasync: rate(dir, Probe::Overwrite)?,
            growing: rate(dir, Probe::Append)?,
            sled_flush: rate(dir, Probe::SledFlush)?,
        })
    }

    /// The lower of each rate of `a` and `b` (before and after a run): the anchor the run is
    /// held to, since a shared machine's disk drifts.
    pub fn lower(a: DiskRates, b: DiskRates) -> Self {
        DiskRates {
            fdatasync: a.fdatasync.min(b.fdatasync),
            growing: a.growing.min(b.growing),
            sled_flush: a.sled_flush.min(b.sled_flush),
        }
    }
}

/// Durable writes per second in `dir` made as `probe` says.
fn rate(dir: &Path, probe: Probe) -> anyhow::Result<f64> {
    let path = dir.join("fdatasync-probe");
    let f = std::fs::File::create(&path)?;
    let block = vec![0xa5u8; BLOCK];
    f.write_all_at(&block, 0)?;
    f.sync_all()?;
    let mut end = BLOCK as u64;
    let t0 = Instant::now();
    for _ in 0..N {
        match probe {
            Probe::Overwrite => f.write_all_at(&block, 0)?,
            Probe::Append => {
                f.write_all_at(&block, end)?;
                end += BLOCK as u64;
            }
            Probe::SledFlush => {
                for _ in 0..2 {
                    f.write_all_at(&block, end)?;
                    sync_range(&f, end, BLOCK)?;
                    end += BLOCK as u64;
                }
            }
        }
        f.sync_data()?;
    }
    let rate = N as f64 / t0.elapsed().as_secs_f64();
    std::fs::remove_file(&path)?;
    Ok(rate)
}

/// What sled 0.34 does after writing a log buffer on Linux: write back `len` bytes at
/// `offset` and wait for it.
fn sync_range(f: &std::fs::File, offset: u64, len: usize) -> std::io::Result<()> {
    let flags = libc::SYNC_FILE_RANGE_WAIT_BEFORE
        | libc::SYNC_FILE_RANGE_WRITE
        | libc::SYNC_FILE_RANGE_WAIT_AFTER;
    // SAFETY: a valid open descriptor, a range inside the file, flags the kernel defines.
    let ret = unsafe { libc::sync_file_range(f.as_raw_fd(), offset as i64, len as i64, flags) };
    if ret < 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}
