//! Issue 18: hostile `.mat` files, refused in one line with exit code 2 in bounded memory.
//! Each runs `echolock fourpoint` on a file written here; the peak RSS of the children
//! (getrusage, the largest of any child waited for, so this file runs only these) must stay
//! under 1 GB.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{bin, tmp};
use std::path::Path;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;

fn element(kind: u32, data: &[u8]) -> Vec<u8> {
    let mut out = kind.to_le_bytes().to_vec();
    out.extend((data.len() as u32).to_le_bytes());
    out.extend(data);
    while out.len() % 8 != 0 {
        out.push(0);
    }
    out
}

fn header() -> Vec<u8> {
    let mut out = vec![b' '; 116];
    out[..20].copy_from_slice(b"MATLAB 5.0 MAT-file,");
    out.extend([0u8; 8]);
    out.extend([0x00, 0x01]);
    out.extend(b"IM");
    out
}

fn array_head(class: u32, dims: &[i32], name: &str) -> Vec<u8> {
    let mut flags = class.to_le_bytes().to_vec();
    flags.extend(0u32.to_le_bytes());
    let d: Vec<u8> = dims.iter().flat_map(|x| x.to_le_bytes()).collect();
    let mut out = element(MI_UINT32, &flags);
    out.extend(element(MI_INT32, &d));
    out.extend(element(MI_INT8, name.as_bytes()));
    out
}

/// zlib of `head` followed by `zeros` zero bytes, streamed (the zeros are never held).
fn deflate_with_zeros(head: &[u8], zeros: usize) -> Vec<u8> {
    use miniz_oxide::deflate::core::{
        CompressorOxide, TDEFLFlush, TDEFLStatus, compress, create_comp_flags_from_zip_params,
    };
    let mut c = CompressorOxide::new(create_comp_flags_from_zip_params(6, 1, 0));
    let mut out = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    let zero = vec![0u8; 1 << 20];
    let mut feed = |mut input: &[u8], flush: TDEFLFlush, out: &mut Vec<u8>| loop {
        let (st, used, made) = compress(&mut c, input, &mut buf, flush);
        out.extend(&buf[..made]);
        input = &input[used..];
        if st == TDEFLStatus::Done || (input.is_empty() && made < buf.len()) {
            break;
        }
    };
    feed(head, TDEFLFlush::None, &mut out);
    let mut left = zeros;
    while left > 0 {
        let k = left.min(zero.len());
        feed(&zero[..k], TDEFLFlush::None, &mut out);
        left -= k;
    }
    feed(&[], TDEFLFlush::Finish, &mut out);
    out
}

/// A compressed variable `name`: a double array of `n` values stored as `n` zero bytes of
/// miUINT8 (MATLAB's own storage for small whole numbers).
fn bomb_variable(name: &str, n: usize) -> Vec<u8> {
    let mut body = array_head(6, &[n as i32, 1], name);
    body.extend(MI_UINT8.to_le_bytes());
    body.extend((n as u32).to_le_bytes());
    let total = body.len() + n.div_ceil(8) * 8;
    let mut head = MI_MATRIX.to_le_bytes().to_vec();
    head.extend((total as u32).to_le_bytes());
    head.extend(&body);
    let z = deflate_with_zeros(&head, total + 8 - head.len());
    let mut out = MI_COMPRESSED.to_le_bytes().to_vec();
    out.extend((z.len() as u32).to_le_bytes());
    out.extend(z);
    out
}

fn zero_field_struct(rows: i32, cols: i32) -> Vec<u8> {
    let mut body = array_head(2, &[rows, cols], "meas");
    body.extend(element(MI_INT32, &1u32.to_le_bytes()));
    body.extend(element(MI_INT8, b""));
    let mut f = header();
    f.extend(element(MI_MATRIX, &body));
    f
}

/// Peak resident memory of the children waited for so far (bytes).
fn children_peak_rss_bytes() -> u64 {
    use nix::sys::resource::{UsageWho, getrusage};
    getrusage(UsageWho::RUSAGE_CHILDREN).unwrap().max_rss() as u64 * 1024
}

fn refused_in_one_line(path: &Path, extra: &[&str]) -> String {
    let out = bin()
        .arg("fourpoint")
        .arg(path)
        .args(extra)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.len() < 400, "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

#[test]
fn hostile_mat_files_are_refused_in_bounded_memory() {
    let dir = tmp("hostile");
    // 1 MB that inflates to 1 GiB of uint8 (8 GiB as f64).
    let mut bomb = header();
    bomb.extend(bomb_variable("meas", 1 << 30));
    assert!(bomb.len() < 1_200_000, "{}", bomb.len());
    let p = dir.join("bomb.mat");
    std::fs::write(&p, &bomb).unwrap();
    let e = refused_in_one_line(&p, &[]);
    assert!(e.contains("memory limit"), "{e}");
    // Four variables of 300 MB each in one file: each fits, together they do not.
    let mut four = header();
    for k in 0..4 {
        four.extend(bomb_variable(&format!("v{k}"), 30 << 20));
    }
    let p4 = dir.join("four.mat");
    std::fs::write(&p4, &four).unwrap();
    let e = refused_in_one_line(&p4, &["--max-memory", "600M"]);
    assert!(e.contains("memory limit 600 MiB"), "{e}");
    // 208 bytes declaring a 1e8 × 1 struct with no fields.
    let z = zero_field_struct(100_000_000, 1);
    assert!(z.len() <= 208);
    let pz = dir.join("zero.mat");
    std::fs::write(&pz, &z).unwrap();
    let e = refused_in_one_line(&pz, &[]);
    assert!(e.contains("100000000×1 struct"), "{e}");
    // 2³¹−1 × 2³¹−1 elements: no capacity overflow.
    let pm = dir.join("max.mat");
    std::fs::write(&pm, zero_field_struct(i32::MAX, i32::MAX)).unwrap();
    refused_in_one_line(&pm, &[]);
    // A device never ends: refused at the limit.
    let e = refused_in_one_line(Path::new("/dev/zero"), &["--max-memory", "8M"]);
    assert!(e.contains("memory limit"), "{e}");
    // A bad limit.
    let out = bin()
        .args(["fourpoint", "x.mat", "--max-memory", "lots"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--max-memory"));
    let peak = children_peak_rss_bytes();
    eprintln!("peak RSS of the children: {:.1} MB", peak as f64 / 1e6);
    assert!(peak < 1_000_000_000, "peak RSS {peak} bytes");
    let _ = std::fs::remove_dir_all(&dir);
}
