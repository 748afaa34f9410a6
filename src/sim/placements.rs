//! IMU mount labels and the paper's placement table D1..D10.
//!
//! Labels run 1..=20: `layer = (label - 1) / 4` (0 = the base layer) and
//! `strut = (label - 1) % 4` (mounts at 90° spacing around the layer's end).

use crate::sim::error::SimError;

/// Number of IMU mounts on the arm (4 struts x 5 layers).
pub const N_MOUNTS: usize = 20;

/// The paper's Table "Time-series data with different sensor placements" (`\label{tab:position}`,
/// Liu, Ikemoto, Yoshimitsu, Ben Amor, "Learning Soft Robot Dynamics using Differentiable Kalman
/// Filters and Spatio-Temporal Embeddings"), exactly as printed, in reading order.
///
/// As printed it has 11 entries for 10 names: "D5" appears twice (row 2 reads
/// `D4 : [2,6,10,16,20], D5 : [2,6,10,13,17], D5 : [3,7,11,13,17]`).
/// D1 = `[1,4,9,14,18]` puts two IMUs on layer 1 (labels 1 and 4) and none on layer 2; every other
/// entry has one IMU per layer, and the paper's running example is Z = `[1,5,9,14,18]`, so D1 may be
/// a typo for that. We do not correct it: see [`PAPER_PLACEMENTS`].
pub const PAPER_TABLE_AS_PRINTED: [(&str, [u8; 5]); 11] = [
    ("D1", [1, 4, 9, 14, 18]),
    ("D2", [1, 5, 9, 15, 19]),
    ("D3", [2, 6, 10, 15, 19]),
    ("D4", [2, 6, 10, 16, 20]),
    ("D5", [2, 6, 10, 13, 17]),
    ("D5", [3, 7, 11, 13, 17]),
    ("D6", [3, 7, 11, 14, 18]),
    ("D7", [3, 7, 11, 16, 20]),
    ("D8", [4, 8, 12, 16, 20]),
    ("D9", [4, 8, 12, 14, 18]),
    ("D10", [4, 8, 12, 15, 19]),
];

/// D1..D10 (index 0 = D1) as we read the paper's table (see [`PAPER_TABLE_AS_PRINTED`]):
/// every entry verbatim; for the duplicated "D5" the first occurrence is taken as D5 (it shares
/// `[2,6,10]` with D3 and D4, as D6/D7 share `[3,7,11]` with the second one), and the second is kept as
/// [`PAPER_D5_SECOND`]. D1 is kept as printed, `[1,4,9,14,18]`.
pub const PAPER_PLACEMENTS: [[u8; 5]; 10] = [
    [1, 4, 9, 14, 18],
    [1, 5, 9, 15, 19],
    [2, 6, 10, 15, 19],
    [2, 6, 10, 16, 20],
    [2, 6, 10, 13, 17],
    [3, 7, 11, 14, 18],
    [3, 7, 11, 16, 20],
    [4, 8, 12, 16, 20],
    [4, 8, 12, 14, 18],
    [4, 8, 12, 15, 19],
];

/// The second "D5" of the printed table, not one of D1..D10 in [`PAPER_PLACEMENTS`].
pub const PAPER_D5_SECOND: [u8; 5] = [3, 7, 11, 13, 17];

/// The paper's running example placement (Sec. "Preliminaries"): Z = `[1,5,9,14,18]`.
pub const PAPER_EXAMPLE: [u8; 5] = [1, 5, 9, 14, 18];

/// Placement `D{d}` of the paper, `d` in 1..=10.
pub fn paper_placement(d: usize) -> Result<[u8; 5], SimError> {
    if (1..=10).contains(&d) {
        Ok(PAPER_PLACEMENTS[d - 1])
    } else {
        Err(SimError::BadPaperPlacement(d))
    }
}

/// Layer (0..5, 0 = base) of a mount label (1..=20).
pub fn layer_of(label: u8) -> usize {
    (label as usize - 1) / 4
}

/// Strut (0..4) of a mount label (1..=20).
pub fn strut_of(label: u8) -> usize {
    (label as usize - 1) % 4
}

/// Which IMUs a run emits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Placement {
    /// These labels, in this order (the order of the observation vector). Any non-empty set of
    /// distinct labels in 1..=20; typically one per layer.
    Labels(Vec<u8>),
    /// The paper's `D{n}`, n in 1..=10 (see [`PAPER_PLACEMENTS`]).
    Paper(usize),
    /// All 20 mounts, in label order.
    All,
}

impl Default for Placement {
    fn default() -> Self {
        Placement::Labels(PAPER_EXAMPLE.to_vec())
    }
}

impl Placement {
    /// The validated labels, in emission order.
    pub fn resolve(&self) -> Result<Vec<u8>, SimError> {
        let labels = match self {
            Placement::Labels(l) => l.clone(),
            Placement::Paper(d) => paper_placement(*d)?.to_vec(),
            Placement::All => (1..=N_MOUNTS as u8).collect(),
        };
        if labels.is_empty() {
            return Err(SimError::EmptyPlacement);
        }
        let mut seen = [false; N_MOUNTS + 1];
        for &l in &labels {
            check_label(l)?;
            if seen[l as usize] {
                return Err(SimError::DuplicateLabel(l));
            }
            seen[l as usize] = true;
        }
        Ok(labels)
    }
}

/// `Ok` for a label in 1..=20.
pub fn check_label(label: u8) -> Result<(), SimError> {
    if (1..=N_MOUNTS as u8).contains(&label) {
        Ok(())
    } else {
        Err(SimError::BadLabel(label))
    }
}
