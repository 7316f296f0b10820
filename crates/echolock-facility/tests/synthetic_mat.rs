//! `.mat` files written by another MATLAB v5 writer (scipy.io.savemat, committed with the
//! script `tests/fixtures/make_synthetic_dy.py`): another PSU name and tilt, five points per
//! set, a truncated last loop and a spike. The reduction must reproduce the values numpy's
//! lstsq stored in the file, from the compressed and the uncompressed variant.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_facility::dy_mat::read_dy_mat;
use echolock_facility::reduction::{self, NoiseChoice};
use std::path::Path;

#[test]
fn scipy_written_dy_files_reduce_exactly() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let mut results = Vec::new();
    for name in ["synthetic_dy_compressed.mat", "synthetic_dy_plain.mat"] {
        let m = read_dy_mat(&dir.join(name)).unwrap();
        assert_eq!(m.psu, "norm");
        assert_eq!(m.tilt_deg, 127.0);
        assert_eq!(m.loops.len(), 3);
        assert_eq!(
            m.loops.iter().map(|l| l.sets.len()).collect::<Vec<_>>(),
            vec![7, 7, 4]
        );
        assert_eq!(m.loops[0].sets[0].currents_a.len(), 5);
        let r = reduction::reduce(&m, NoiseChoice::Pooled).unwrap();
        let g = reduction::compare(&r, m.facility.as_ref().unwrap()).unwrap();
        assert_eq!(g.compared, 18);
        assert!(g.max() < 1e-9, "{name}: {g:?}");
        assert_eq!(r.means.len(), 7);
        assert_eq!(r.means[3].loops, 3);
        assert_eq!(r.means[4].loops, 2);
        results.push(r);
    }
    assert_eq!(results[0], results[1]);
}
