//! Corrupt length fields in bags (records, strings, maps, chunks): reading must fail with an
//! error, never panic, and must not allocate what the field claims. A counting allocator records the peak of
//! bytes in use.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use tensegrity_denkf::bag::{BagError, BagReader};

struct PeakCounting;

static IN_USE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for PeakCounting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = IN_USE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        IN_USE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: PeakCounting = PeakCounting;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";

fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![opcode];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

fn string(s: &str) -> Vec<u8> {
    let mut r = (s.len() as u32).to_le_bytes().to_vec();
    r.extend_from_slice(s.as_bytes());
    r
}

/// Magic and a `ros2` header record, as every bag starts.
fn start() -> Vec<u8> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend(record(0x01, &[string("ros2"), string("test")].concat()));
    bytes
}

/// Reads the whole bag; returns the error it ended with and the peak allocation meanwhile.
fn read(path: &Path) -> (Option<BagError>, usize) {
    PEAK.store(IN_USE.load(Ordering::Relaxed), Ordering::Relaxed);
    let before = IN_USE.load(Ordering::Relaxed);
    let error = BagReader::open(path).unwrap().find_map(|item| item.err());
    (error, PEAK.load(Ordering::Relaxed) - before)
}

// One test, so that no other test allocates while the peak is measured.
#[test]
fn length_fields_do_not_size_allocations() {
    let dir = tempfile::tempdir().unwrap();
    let limit = 16 << 20;

    // A message record claiming 900 MiB, in a file of a few dozen bytes (the reader used to
    // allocate the claimed length at once).
    let mut bytes = start();
    bytes.push(0x05);
    bytes.extend_from_slice(&(900u64 << 20).to_le_bytes());
    bytes.extend_from_slice(&[0; 10]);
    let path = dir.path().join("long-record.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let (error, peak) = read(&path);
    assert!(matches!(error, Some(BagError::Damaged { .. })), "{error:?}");
    assert!(peak < limit, "peak allocation {peak} bytes");

    // A fuzzing input: a header record of 4 bytes whose profile string claims 1 GB (parsing it
    // used to reserve the claimed length).
    let bytes = b"\x89MCAP0\r\n\x01\x04\x00\x00\x00\x00\x00\x00\x00<08<";
    let path = dir.path().join("long-header-string.mcap");
    std::fs::write(&path, bytes).unwrap();
    let (error, peak) = read(&path);
    assert!(matches!(error, Some(BagError::Damaged { .. })), "{error:?}");
    assert!(peak < limit, "peak allocation {peak} bytes");

    // A channel whose metadata map holds a value claiming 4 GiB.
    let mut channel = vec![1, 0, 0, 0];
    channel.extend(string("/t"));
    channel.extend(string("cdr"));
    let mut map = string("offered_qos_profiles");
    map.extend_from_slice(&u32::MAX.to_le_bytes());
    channel.extend_from_slice(&(map.len() as u32).to_le_bytes());
    channel.extend(map);
    let mut bytes = start();
    bytes.extend(record(0x04, &channel));
    let path = dir.path().join("long-channel-metadata.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let (error, peak) = read(&path);
    assert!(matches!(error, Some(BagError::Damaged { .. })), "{error:?}");
    assert!(peak < limit, "peak allocation {peak} bytes");

    // An attachment record without room for its CRC (parsing it used to panic).
    let mut attachment = vec![0; 16];
    attachment.extend(string("a"));
    attachment.extend(string("text/plain"));
    attachment.extend_from_slice(&0u64.to_le_bytes());
    let mut bytes = start();
    bytes.extend(record(0x09, &attachment));
    let path = dir.path().join("attachment-without-crc.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let (error, _) = read(&path);
    assert!(matches!(error, Some(BagError::Damaged { .. })), "{error:?}");

    // An uncompressed chunk whose first record claims 900 MiB.
    let mut records = vec![0x05];
    records.extend_from_slice(&(900u64 << 20).to_le_bytes());
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // start time
    chunk.extend_from_slice(&0u64.to_le_bytes()); // end time
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes()); // uncompressed size
    chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed CRC (none)
    chunk.extend(string("")); // compression
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes()); // records' size
    chunk.extend_from_slice(&records);
    let mut bytes = start();
    bytes.extend(record(0x06, &chunk));
    let path = dir.path().join("long-chunk-record.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let (error, peak) = read(&path);
    assert!(error.is_some());
    assert!(peak < limit, "peak allocation {peak} bytes");

    // A zstd chunk of 9 bytes whose record claims 900 MiB (the reader used to reserve them
    // for the decompressed record).
    let compressed = [
        0x28, 0xb5, 0x2f, 0xfd, 0x00, 0x58, 0x49, 0x00, 0x00, 0x05, 0x00, 0x00, 0x40, 0x38, 0x00,
        0x00, 0x00, 0x00,
    ];
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes());
    chunk.extend_from_slice(&0u64.to_le_bytes());
    chunk.extend_from_slice(&9u64.to_le_bytes());
    chunk.extend_from_slice(&0u32.to_le_bytes());
    chunk.extend(string("zstd"));
    chunk.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&compressed);
    let mut bytes = start();
    bytes.extend(record(0x06, &chunk));
    let path = dir.path().join("long-zstd-chunk.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let (error, peak) = read(&path);
    assert!(error.is_some());
    assert!(peak < limit, "peak allocation {peak} bytes");
}
