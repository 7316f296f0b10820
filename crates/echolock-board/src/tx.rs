//! The board's outgoing byte queue: whole frames go in or none of a frame does, bytes come
//! out as the link takes them.

/// A ring buffer of `N` bytes.
#[derive(Clone, Debug)]
pub struct TxQueue<const N: usize> {
    buf: [u8; N],
    head: usize,
    len: usize,
}

impl<const N: usize> Default for TxQueue<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> TxQueue<N> {
    /// Empty.
    pub const fn new() -> Self {
        TxQueue {
            buf: [0; N],
            head: 0,
            len: 0,
        }
    }

    /// Bytes waiting.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Nothing waiting.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Free space (bytes).
    pub fn free(&self) -> usize {
        N - self.len
    }

    /// Append all of `bytes`, or nothing if they do not fit; true if appended.
    pub fn push_all(&mut self, bytes: &[u8]) -> bool {
        if bytes.len() > self.free() {
            return false;
        }
        for &b in bytes {
            let i = (self.head + self.len) % N;
            self.buf[i] = b;
            self.len += 1;
        }
        true
    }

    /// Move up to `out.len()` bytes out; returns how many.
    pub fn pop_into(&mut self, out: &mut [u8]) -> usize {
        let n = out.len().min(self.len);
        for o in out.iter_mut().take(n) {
            *o = self.buf[self.head];
            self.head = (self.head + 1) % N;
        }
        self.len -= n;
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_go_in_whole_and_come_out_in_order() {
        let mut q = TxQueue::<8>::new();
        assert!(q.push_all(&[1, 2, 3, 4, 5]));
        assert!(!q.push_all(&[6, 7, 8, 9]));
        let mut out = [0u8; 3];
        assert_eq!(q.pop_into(&mut out), 3);
        assert_eq!(out, [1, 2, 3]);
        assert!(q.push_all(&[6, 7, 8, 9, 10]));
        let mut out = [0u8; 16];
        assert_eq!(q.pop_into(&mut out), 7);
        assert_eq!(&out[..7], &[4, 5, 6, 7, 8, 9, 10]);
        assert!(q.is_empty());
    }
}
