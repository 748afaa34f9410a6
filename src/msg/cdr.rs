//! CDR (XCDR1, little endian) encoding with the 4-byte encapsulation header, as ROS 2 puts on the
//! wire and rosbag2 stores in bags.

use byteorder::{BigEndian, LittleEndian};
use serde::{de::DeserializeOwned, Serialize};

/// Encapsulation header of plain CDR, little endian (`CDR_LE`), options zero.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR payload could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// The payload is shorter than the 4-byte encapsulation header.
    #[error("CDR payload of {0} bytes is shorter than the 4-byte encapsulation header")]
    TooShort(usize),
    /// The encapsulation is not plain CDR (XCDR2 or a parameter list, say).
    #[error("unsupported CDR encapsulation 0x{0:04x} (expected CDR_LE 0x0001 or CDR_BE 0x0000)")]
    UnsupportedEncapsulation(u16),
    /// The serde layer failed (truncated body, invalid UTF-8, bad bool ...).
    #[error("CDR body: {0}")]
    Body(#[from] cdr_encoding::Error),
}

/// Serialises `msg` to a fresh buffer: encapsulation header plus little-endian CDR body.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::with_capacity(64);
    encode_into(msg, &mut out)?;
    Ok(out)
}

/// Serialises `msg` into `out` (cleared first), reusing its capacity.
pub fn encode_into<T: Serialize>(msg: &T, out: &mut Vec<u8>) -> Result<(), CdrError> {
    out.clear();
    out.extend_from_slice(&CDR_LE_HEADER);
    // Alignment in CDR is relative to the end of the encapsulation header; the serialiser counts
    // positions from where it starts writing, so it can append to `out` directly.
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut *out, msg)?;
    Ok(())
}

/// Serialises `msg` as a little-endian CDR body alone (no encapsulation header): for payloads
/// whose header is written by someone else (a service reply after rmw_cyclonedds' header).
pub fn encode_body(msg: &impl Serialize) -> Result<Vec<u8>, CdrError> {
    Ok(cdr_encoding::to_vec::<_, LittleEndian>(msg)?)
}

/// Deserialises a little-endian CDR body alone (no encapsulation header).
pub fn decode_body<T: DeserializeOwned>(body: &[u8]) -> Result<T, CdrError> {
    Ok(cdr_encoding::from_bytes::<T, LittleEndian>(body)?.0)
}

/// Deserialises a payload that starts with the encapsulation header (CDR_LE or CDR_BE).
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError::TooShort(payload.len()));
    }
    let representation = u16::from_be_bytes([payload[0], payload[1]]);
    let body = &payload[4..];
    let (value, _) = match representation {
        0x0001 => cdr_encoding::from_bytes::<T, LittleEndian>(body)?,
        0x0000 => cdr_encoding::from_bytes::<T, BigEndian>(body)?,
        other => return Err(CdrError::UnsupportedEncapsulation(other)),
    };
    Ok(value)
}

/// Decodes only the leading `std_msgs/Header` of a payload: every stamped message starts with one.
pub fn decode_header(payload: &[u8]) -> Result<crate::msg::std_msgs::Header, CdrError> {
    decode(payload)
}

/// Whether a `ros2msg` definition's first field is `std_msgs/Header` (so [`decode_header`] applies).
pub fn definition_starts_with_header(definition: &str) -> bool {
    definition
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .find(|l| !l.is_empty())
        .is_some_and(|l| {
            let ty = l.split_whitespace().next().unwrap_or("");
            ty == "std_msgs/Header" || ty == "std_msgs/msg/Header" || ty == "Header"
        })
}
