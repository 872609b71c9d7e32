//! ROS 2's wire format for `mm-export --to ros2`: little-endian CDR (XCDR1, what rmw_fastrtps
//! and rosbag2 write), with the 4-byte encapsulation header and each primitive aligned to its
//! size counted from after that header. Only what the exported message types use.

/// One message being serialised.
#[derive(Debug)]
pub(crate) struct Cdr {
    buf: Vec<u8>,
}

/// CDR_LE: representation id 0x0001, options 0.
const ENCAPSULATION: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl Cdr {
    /// An empty message, reusing `buf`'s allocation.
    pub(crate) fn new(mut buf: Vec<u8>) -> Cdr {
        buf.clear();
        buf.extend_from_slice(&ENCAPSULATION);
        Cdr { buf }
    }

    /// The serialised bytes.
    pub(crate) fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, size: usize) {
        let at = self.buf.len() - ENCAPSULATION.len();
        let pad = (size - at % size) % size;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub(crate) fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub(crate) fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A string: its length with the terminating NUL, the bytes, the NUL.
    pub(crate) fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A sequence's length; its elements follow.
    pub(crate) fn len(&mut self, n: usize) {
        self.u32(n as u32);
    }

    pub(crate) fn f64s(&mut self, values: &[f64]) {
        self.len(values.len());
        for &v in values {
            self.f64(v);
        }
    }

    /// `builtin_interfaces/Time` from nanoseconds since the Unix epoch.
    pub(crate) fn time(&mut self, nanos: u64) {
        self.i32((nanos / 1_000_000_000) as i32);
        self.u32((nanos % 1_000_000_000) as u32);
    }

    /// `std_msgs/Header`.
    pub(crate) fn header(&mut self, stamp_nanos: u64, frame_id: &str) {
        self.time(stamp_nanos);
        self.string(frame_id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes worked out by hand from the CDR rules: a Header (stamp 1.5 s, frame "ab")
    /// then a float64 sequence, which pads to 8 after its count.
    #[test]
    fn alignment_counts_from_after_the_encapsulation_header() {
        let mut c = Cdr::new(Vec::new());
        c.header(1_500_000_000, "ab");
        c.f64s(&[2.0]);
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1i32.to_le_bytes()); // sec, at 0
        want.extend_from_slice(&500_000_000u32.to_le_bytes()); // nanosec, at 4
        want.extend_from_slice(&3u32.to_le_bytes()); // "ab\0" length, at 8
        want.extend_from_slice(b"ab\0"); // at 12..15
        want.push(0); // pad to 16
        want.extend_from_slice(&1u32.to_le_bytes()); // count, at 16
        want.extend_from_slice(&[0; 4]); // pad to 24
        want.extend_from_slice(&2.0f64.to_le_bytes());
        assert_eq!(c.into_bytes(), want);
    }
}
