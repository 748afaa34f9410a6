//! A pass over an MCAP file's record headers before it is read: finds the first uncompressed
//! chunk whose inner records run past the chunk's stated records size. The mcap crate's
//! streaming reader subtracts each inner record's length from what the chunk has left without
//! checking (found by fuzzing), so the reader must never be fed such a chunk: [`BagReader`]
//! stops feeding it at the chunk and reports the damage there.
//!
//! Only headers are read: 9 bytes per top-level record (compressed chunks are skipped whole) and
//! per inner record of an uncompressed chunk. Anything else that is wrong (a truncated record, a
//! bad length) ends the pass with no finding: the reader reports it.
//!
//! [`BagReader`]: super::BagReader

use std::io::{self, Read, Seek, SeekFrom};

const MAGIC_LEN: u64 = 8;
const OPCODE_LEN: u64 = 9;
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
/// start time, end time, uncompressed size (u64 each), uncompressed CRC (u32).
const CHUNK_FIXED: u64 = 8 + 8 + 8 + 4;

/// An uncompressed chunk whose records do not fit it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkOverrun {
    /// File offset of the chunk record.
    pub chunk_at: u64,
    /// File offset of the inner record that runs past the chunk's records.
    pub record_at: u64,
}

fn read_u64(r: &mut impl Read) -> io::Result<u64> {
    let mut b = [0; 8];
    r.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

fn read_u32(r: &mut impl Read) -> io::Result<u32> {
    let mut b = [0; 4];
    r.read_exact(&mut b)?;
    Ok(u32::from_le_bytes(b))
}

/// Opcode and length of the record at `at`.
fn header(f: &mut (impl Read + Seek), at: u64) -> io::Result<(u8, u64)> {
    f.seek(SeekFrom::Start(at))?;
    let mut op = [0; 1];
    f.read_exact(&mut op)?;
    Ok((op[0], read_u64(f)?))
}

/// The first overrunning uncompressed chunk of the `len` bytes of `f`, if any. Leaves the
/// position anywhere: seek before reading on.
pub fn first_chunk_overrun(
    f: &mut (impl Read + Seek),
    len: u64,
) -> io::Result<Option<ChunkOverrun>> {
    let mut at = MAGIC_LEN;
    while at + OPCODE_LEN <= len {
        let Ok((opcode, record_len)) = header(f, at) else {
            return Ok(None);
        };
        let body = at + OPCODE_LEN;
        let Some(end) = body.checked_add(record_len).filter(|&e| e <= len) else {
            return Ok(None);
        };
        match opcode {
            OP_FOOTER => return Ok(None),
            OP_CHUNK => {
                if let Some(record_at) = overrun_in_chunk(f, body, end)? {
                    return Ok(Some(ChunkOverrun {
                        chunk_at: at,
                        record_at,
                    }));
                }
            }
            _ => {}
        }
        at = end;
    }
    Ok(None)
}

/// The inner record of the chunk body `body..end` that runs past its records, for an
/// uncompressed chunk; `None` for compressed or consistent ones.
fn overrun_in_chunk(f: &mut (impl Read + Seek), body: u64, end: u64) -> io::Result<Option<u64>> {
    if body + CHUNK_FIXED + 4 > end {
        return Ok(None);
    }
    f.seek(SeekFrom::Start(body + CHUNK_FIXED))?;
    let compression_len = read_u32(f)? as u64;
    if compression_len != 0 {
        return Ok(None);
    }
    let size_at = body + CHUNK_FIXED + 4;
    if size_at + 8 > end {
        return Ok(None);
    }
    let records_size = read_u64(f)?;
    let records = size_at + 8;
    let Some(records_end) = records.checked_add(records_size).filter(|&e| e <= end) else {
        return Ok(None);
    };
    let mut at = records;
    while at < records_end {
        if at + OPCODE_LEN > records_end {
            return Ok(Some(at));
        }
        let (_, len) = header(f, at)?;
        match (at + OPCODE_LEN).checked_add(len) {
            Some(next) if next <= records_end => at = next,
            _ => return Ok(Some(at)),
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn chunk(compression: &str, records_size: u64, records: &[u8]) -> Vec<u8> {
        let mut c = vec![0; CHUNK_FIXED as usize];
        c.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        c.extend_from_slice(compression.as_bytes());
        c.extend_from_slice(&records_size.to_le_bytes());
        c.extend_from_slice(records);
        record(OP_CHUNK, &c)
    }

    fn file(records: &[Vec<u8>]) -> Vec<u8> {
        let mut bytes = b"\x89MCAP0\r\n".to_vec();
        bytes.extend(record(0x01, b"header"));
        for r in records {
            bytes.extend_from_slice(r);
        }
        bytes
    }

    fn check(bytes: &[u8]) -> Option<ChunkOverrun> {
        first_chunk_overrun(&mut Cursor::new(bytes), bytes.len() as u64).unwrap()
    }

    #[test]
    fn finds_the_record_that_overruns_an_uncompressed_chunk() {
        let inner = [record(0x05, &[0; 6]), record(0x05, &[0; 15])].concat();
        let good = chunk("", inner.len() as u64, &inner);
        let bad = chunk("", inner.len() as u64 - 4, &inner);
        assert_eq!(check(&file(&[good.clone(), good.clone()])), None);
        let bytes = file(&[good.clone(), bad]);
        let chunk_at = 8 + 9 + 6 + good.len() as u64;
        let records = chunk_at + 9 + CHUNK_FIXED + 4 + 8;
        assert_eq!(
            check(&bytes),
            Some(ChunkOverrun {
                chunk_at,
                record_at: records + 15,
            })
        );
    }

    #[test]
    fn compressed_truncated_and_empty_files_have_no_finding() {
        let inner = record(0x05, &[0; 15]);
        assert_eq!(check(&file(&[chunk("zstd", 3, &inner)])), None);
        let mut truncated = file(&[chunk("", 5, &inner)]);
        truncated.truncate(truncated.len() - 10);
        assert_eq!(check(&truncated), None);
        assert_eq!(check(b""), None);
        assert_eq!(
            check(b"\x89MCAP0\r\n\x06\xff\xff\xff\xff\xff\xff\xff\xff"),
            None
        );
    }
}
