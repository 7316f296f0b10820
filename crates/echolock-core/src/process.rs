//! The one shape of every block, after QUARTIQ idsp's `SplitProcess`: the coefficients are
//! the block itself (`&self`, derived once from physical settings), the run-time state is a
//! separate value (`&mut S`), so that one configuration drives several lanes (the I and Q
//! of a lock-in) and a configuration can be swapped under a running state.
//!
//! ```
//! use echolock_core::lowpass::{Lowpass, LowpassState};
//! use echolock_core::process::Process;
//! let lp = Lowpass::new(0.05, 1000.0).unwrap();
//! let (mut i, mut q) = (LowpassState::default(), LowpassState::default());
//! let (yi, yq) = (lp.process(&mut i, 1.0), lp.process(&mut q, -1.0));
//! assert_eq!(yi, -yq);
//! let mut out = [0.0; 4];
//! lp.block(&mut i, &[1.0; 4], &mut out);
//! assert!(out[3] > out[0]);
//! ```

/// A block with input `X`, output `Y` and state `S`.
pub trait Process<X: Copy, Y, S> {
    /// One input in, one output out.
    fn process(&self, state: &mut S, x: X) -> Y;

    /// A block of inputs: `y[i] = process(x[i])` for the shorter of the two slices.
    #[inline]
    fn block(&self, state: &mut S, x: &[X], y: &mut [Y]) {
        for (x, y) in x.iter().zip(y.iter_mut()) {
            *y = self.process(state, *x);
        }
    }
}
