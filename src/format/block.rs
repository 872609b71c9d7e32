//! The step-major layout of the arm-rate blocks (`schemas/mm/v1/recording.proto`): a block
//! message carries `steps` consecutive steps from `first_step`; per-joint arrays hold
//! `JOINTS` values per step, step-major (entry `k * JOINTS + j` is joint j at step
//! `first_step + k`), per-step arrays one value per step. Every reader and writer indexes
//! blocks through here, so the layout is written down once.

/// Joints per step in a per-joint array.
pub(crate) const JOINTS: usize = 3;

/// A block array ended before its declared step count: the file is malformed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ShortBlock;

impl std::fmt::Display for ShortBlock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("block shorter than its step count")
    }
}

impl std::error::Error for ShortBlock {}

/// The first two fields every block message starts with (`first_step = 1`, `steps = 2`):
/// decoding a block as this skips its arrays, for a reader that needs only where the block
/// lies (the verifier learns where a run ended from its plant blocks this way).
#[derive(Clone, Copy, PartialEq, Eq, prost::Message)]
pub(crate) struct BlockSpan {
    /// The block's first step.
    #[prost(uint64, tag = "1")]
    pub first_step: u64,
    /// How many consecutive steps it holds.
    #[prost(uint32, tag = "2")]
    pub steps: u32,
}

impl BlockSpan {
    /// The span of a block message from its first fields alone: a block writes its fields in
    /// tag order, so reading stops at the first array. A twentieth of decoding the message as
    /// a `BlockSpan` (which still walks every array to skip it): the verifier reads every
    /// plant block this way (`verify_20s` in `benches/budgets.toml`).
    pub fn read(mut data: &[u8]) -> Result<BlockSpan, prost::DecodeError> {
        use prost::encoding::{decode_key, decode_varint, WireType};
        let mut span = BlockSpan::default();
        while !data.is_empty() {
            match decode_key(&mut data)? {
                (1, WireType::Varint) => span.first_step = decode_varint(&mut data)?,
                // uint32 on the wire: the low 32 bits, as prost reads it.
                (2, WireType::Varint) => span.steps = decode_varint(&mut data)? as u32,
                _ => break,
            }
        }
        Ok(span)
    }
}

/// Position of joint `joint` at block step `k` in a per-joint array.
pub const fn index(k: usize, joint: usize) -> usize {
    k * JOINTS + joint
}

/// Block step and joint of entry `i` of a per-joint array (the inverse of [`index`]).
pub(crate) const fn step_and_joint(i: usize) -> (usize, usize) {
    (i / JOINTS, i % JOINTS)
}

/// Joint `joint` at block step `k`.
pub(crate) fn joint_at<T: Copy>(values: &[T], k: usize, joint: usize) -> Result<T, ShortBlock> {
    values.get(index(k, joint)).copied().ok_or(ShortBlock)
}

/// All joints at block step `k`.
pub(crate) fn joints_at<T: Copy>(values: &[T], k: usize) -> Result<[T; JOINTS], ShortBlock> {
    values
        .get(index(k, 0)..index(k + 1, 0))
        .map(|s| std::array::from_fn(|j| s[j]))
        .ok_or(ShortBlock)
}

/// The value of a per-step array at block step `k`.
pub(crate) fn step_at<T: Copy>(values: &[T], k: usize) -> Result<T, ShortBlock> {
    values.get(k).copied().ok_or(ShortBlock)
}

/// Every complete step of a per-joint array, in order (a ragged tail is left out).
pub fn steps<T: Copy>(values: &[T]) -> impl Iterator<Item = [T; JOINTS]> + '_ {
    values.chunks_exact(JOINTS).map(|c| std::array::from_fn(|j| c[j]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_span_read_from_the_first_fields_is_the_decoded_one() {
        use prost::Message;
        for (first_step, steps) in [(0, 0), (0, 1), (1, 20), (123_456_789_012, 4_000_000_000)] {
            let m = crate::wire::PlantState {
                first_step,
                steps,
                q_rad: vec![1.0; 3 * steps.min(5) as usize],
                x_o_m: vec![2.0; steps.min(5) as usize],
                ..Default::default()
            };
            let bytes = m.encode_to_vec();
            let decoded = BlockSpan::decode(&bytes[..]).unwrap();
            assert_eq!(BlockSpan::read(&bytes).unwrap(), decoded);
            assert_eq!((decoded.first_step, decoded.steps), (first_step, steps));
        }
        assert!(BlockSpan::read(&[0x08, 0xff]).is_err(), "a varint cut short");
    }

    #[test]
    fn index_is_step_major_and_inverts() {
        // Two steps of three joints: [s0j0, s0j1, s0j2, s1j0, s1j1, s1j2].
        let v = [0.0, 0.1, 0.2, 1.0, 1.1, 1.2];
        assert_eq!(joint_at(&v, 1, 2), Ok(1.2));
        assert_eq!(joint_at(&v, 0, 1), Ok(0.1));
        assert_eq!(joints_at(&v, 1), Ok([1.0, 1.1, 1.2]));
        for i in 0..v.len() {
            let (k, j) = step_and_joint(i);
            assert_eq!(index(k, j), i);
        }
    }

    #[test]
    fn short_blocks_are_errors_not_panics() {
        let v = [0.0, 0.1, 0.2, 1.0];
        assert_eq!(joint_at(&v, 1, 1), Err(ShortBlock));
        assert_eq!(joints_at(&v, 1), Err(ShortBlock));
        assert_eq!(step_at(&v, 4), Err(ShortBlock));
        assert_eq!(step_at(&v, 3), Ok(1.0));
        // The ragged tail is not a step.
        assert_eq!(steps(&v).collect::<Vec<_>>(), vec![[0.0, 0.1, 0.2]]);
        assert_eq!(ShortBlock.to_string(), "block shorter than its step count");
    }
}
