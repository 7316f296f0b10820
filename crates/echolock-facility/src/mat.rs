//! A small, defensive reader for MATLAB v5 `.mat` files (MathWorks, *MAT-File Format*,
//! "Level 5 MAT-File Format"): the subset a facility's measurement files use — numeric
//! arrays (any storage type: MATLAB stores doubles as `miUINT8`, `miINT16`, … when the values
//! allow), logical and char arrays, nested structs and cells, `miCOMPRESSED` (zlib) elements,
//! both byte orders. Sparse matrices, objects and function handles are returned as
//! [`MatValue::Unsupported`] rather than refused, so a file that holds them elsewhere can
//! still be read.
//!
//! Nothing in a file is trusted: every length is checked against the bytes that remain,
//! array sizes are checked for overflow and against the data present before anything is
//! allocated, and nesting is limited. What a parse keeps in memory — the file, a compressed
//! variable's inflated bytes while it is parsed, every value (an `f64` per number whatever
//! its storage type, the nodes of structs and cells, zero-field structs included) — is
//! charged against a memory limit ([`crate::limits`], 512 MiB by default) *before* it is
//! allocated; a compressed variable's declared size is checked before it is inflated, and
//! its inflation stops at what the limit leaves. Any byte string gives a value or a
//! [`MatError`] (with the byte offset and the variable/field path), never a panic — a
//! property test and a coverage-guided fuzzer (`fuzz/`) feed it arbitrary and mutated files.

/// Why a `.mat` file could not be read.
#[derive(Clone, Debug, PartialEq)]
pub struct MatError {
    /// Byte offset of the problem: in the file, or inside the inflated variable named by
    /// `path` for compressed variables.
    pub offset: usize,
    /// Variable and field path (`meas.loop(2).rawdata(17).counts`); empty at top level.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for MatError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.path.is_empty() {
            write!(f, "byte {}: {}", self.offset, self.message)
        } else {
            write!(
                f,
                "`{}` (byte {}): {}",
                self.path, self.offset, self.message
            )
        }
    }
}

impl std::error::Error for MatError {}

/// MATLAB class of a numeric array.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NumericClass {
    /// `double`.
    Double,
    /// `single`.
    Single,
    /// `int8`.
    Int8,
    /// `uint8` (also `logical`).
    Uint8,
    /// `int16`.
    Int16,
    /// `uint16`.
    Uint16,
    /// `int32`.
    Int32,
    /// `uint32`.
    Uint32,
    /// `int64`.
    Int64,
    /// `uint64`.
    Uint64,
}

/// A numeric (or logical) array, converted to `f64`, column-major.
#[derive(Clone, Debug, PartialEq)]
pub struct NumericArray {
    /// MATLAB class.
    pub class: NumericClass,
    /// Dimensions.
    pub dims: Vec<usize>,
    /// Real part, column-major.
    pub real: Vec<f64>,
    /// Imaginary part, for complex arrays.
    pub imag: Option<Vec<f64>>,
    /// A `logical` array.
    pub logical: bool,
}

/// A struct array: `elements[k][f]` is field `fields[f]` of element k (column-major).
#[derive(Clone, Debug, PartialEq)]
pub struct StructArray {
    /// Dimensions.
    pub dims: Vec<usize>,
    /// Field names.
    pub fields: Vec<String>,
    /// Field values per element.
    pub elements: Vec<Vec<MatValue>>,
}

/// A value stored in a `.mat` file.
#[derive(Clone, Debug, PartialEq)]
pub enum MatValue {
    /// Numeric or logical array.
    Numeric(NumericArray),
    /// Character array (rows concatenated for a multi-row array).
    Char {
        /// Dimensions.
        dims: Vec<usize>,
        /// The text.
        text: String,
    },
    /// Struct array.
    Struct(StructArray),
    /// Cell array (column-major).
    Cell {
        /// Dimensions.
        dims: Vec<usize>,
        /// Elements.
        elements: Vec<MatValue>,
    },
    /// A class this reader does not decode (sparse, object, function handle, opaque).
    Unsupported {
        /// MATLAB class number.
        class: u8,
    },
}

/// A parsed file.
#[derive(Clone, Debug, PartialEq)]
pub struct MatFile {
    /// The header's descriptive text.
    pub header_text: String,
    /// Top-level variables in file order.
    pub variables: Vec<(String, MatValue)>,
}

impl MatFile {
    /// The variable `name`.
    pub fn get(&self, name: &str) -> Option<&MatValue> {
        self.variables
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v)
    }
}

impl MatValue {
    /// Number of elements (product of the dimensions).
    pub fn numel(&self) -> usize {
        match self {
            MatValue::Numeric(a) => a.real.len(),
            MatValue::Char { text, .. } => text.chars().count(),
            MatValue::Struct(s) => s.elements.len(),
            MatValue::Cell { elements, .. } => elements.len(),
            MatValue::Unsupported { .. } => 0,
        }
    }

    /// Field `name` of element `index` (0-based, column-major) of a struct array.
    pub fn field_at(&self, index: usize, name: &str) -> Option<&MatValue> {
        match self {
            MatValue::Struct(s) => {
                let f = s.fields.iter().position(|n| n == name)?;
                s.elements.get(index)?.get(f)
            }
            _ => None,
        }
    }

    /// Field `name` of the first element of a struct array.
    pub fn field(&self, name: &str) -> Option<&MatValue> {
        self.field_at(0, name)
    }

    /// The real values of a numeric array.
    pub fn numbers(&self) -> Option<&[f64]> {
        match self {
            MatValue::Numeric(a) => Some(&a.real),
            _ => None,
        }
    }

    /// The text of a char array.
    pub fn text(&self) -> Option<&str> {
        match self {
            MatValue::Char { text, .. } => Some(text),
            _ => None,
        }
    }

    /// A short description for messages: `1×4 double`, `1×3 struct`, `char`.
    pub fn describe(&self) -> String {
        let dims = |d: &[usize]| {
            d.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join("×")
        };
        match self {
            MatValue::Numeric(a) => format!("{} {:?}", dims(&a.dims), a.class).to_lowercase(),
            MatValue::Char { dims: d, .. } => format!("{} char", self::dims_str(d)),
            MatValue::Struct(s) => format!("{} struct", dims(&s.dims)),
            MatValue::Cell { dims: d, .. } => format!("{} cell", self::dims_str(d)),
            MatValue::Unsupported { class } => format!("unsupported class {class}"),
        }
    }
}

fn dims_str(d: &[usize]) -> String {
    d.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join("×")
}

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;
const MI_UTF32: u32 = 18;

/// Deepest nesting of structs and cells accepted.
pub const MAX_DEPTH: usize = 48;
/// Largest inflated size of one compressed variable (bytes), whatever the memory limit.
pub const MAX_INFLATED_BYTES: usize = 1 << 30;

/// The memory a parse may still use: every allocation that grows with the file is charged
/// here first.
struct Budget {
    limit: usize,
    used: std::cell::Cell<usize>,
}

impl Budget {
    fn new(limit: usize) -> Self {
        Budget {
            limit,
            used: std::cell::Cell::new(0),
        }
    }

    fn left(&self) -> usize {
        self.limit.saturating_sub(self.used.get())
    }

    /// Charge `count × each` bytes for `what`, or refuse.
    fn charge(
        &self,
        ctx: &Ctx,
        offset: usize,
        count: usize,
        each: usize,
        what: impl FnOnce() -> String,
    ) -> Result<(), MatError> {
        let need = count.checked_mul(each);
        match need {
            Some(n) if n <= self.left() => {
                self.used.set(self.used.get() + n);
                Ok(())
            }
            _ => Err(ctx.err(
                offset,
                format!(
                    "{} would need {} of memory, more than the {} left of the memory limit {} (raise it with --max-memory)",
                    what(),
                    crate::limits::human_bytes(count as u128 * each as u128),
                    crate::limits::human_bytes(self.left() as u128),
                    crate::limits::human_bytes(self.limit as u128)
                ),
            )),
        }
    }

    fn release(&self, bytes: usize) {
        self.used.set(self.used.get().saturating_sub(bytes));
    }
}

const VALUE_BYTES: usize = std::mem::size_of::<MatValue>();
const VEC_BYTES: usize = std::mem::size_of::<Vec<MatValue>>();
const STRING_BYTES: usize = std::mem::size_of::<String>();

#[derive(Clone, Copy)]
struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
    big_endian: bool,
    /// Offset of `data[0]` in the original file (0 inside an inflated variable).
    base: usize,
}

struct Element<'a> {
    kind: u32,
    data: &'a [u8],
    /// Offset of the data in the stream.
    at: usize,
}

struct Ctx {
    path: String,
}

impl Ctx {
    fn err(&self, offset: usize, message: impl ToString) -> MatError {
        MatError {
            offset,
            path: self.path.clone(),
            message: message.to_string(),
        }
    }
}

impl<'a> Cursor<'a> {
    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn offset(&self) -> usize {
        self.base + self.pos
    }

    fn u32_at(&self, bytes: &[u8]) -> u32 {
        let b = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        }
    }

    /// The next data element (tag + data, padding skipped).
    fn element(&mut self, ctx: &Ctx) -> Result<Element<'a>, MatError> {
        if self.remaining() < 8 {
            return Err(ctx.err(
                self.offset(),
                format!(
                    "truncated: a data element needs an 8-byte tag, {} bytes left",
                    self.remaining()
                ),
            ));
        }
        let tag = &self.data[self.pos..self.pos + 8];
        let first = self.u32_at(&tag[0..4]);
        // Small data element: type and size share the first word, data in the second.
        // (The layout is the same in both byte orders once the word is read as a u32.)
        let small_bytes = first >> 16;
        if small_bytes != 0 {
            let kind = first & 0xffff;
            let n = small_bytes as usize;
            if n > 4 {
                return Err(ctx.err(
                    self.offset(),
                    format!("small data element claims {n} bytes (at most 4)"),
                ));
            }
            let at = self.offset() + 4;
            let data = &self.data[self.pos + 4..self.pos + 4 + n];
            self.pos += 8;
            return Ok(Element { kind, data, at });
        }
        let kind = first;
        let n = self.u32_at(&tag[4..8]) as usize;
        let start = self.pos + 8;
        if n > self.data.len() - start {
            return Err(ctx.err(
                self.offset(),
                format!(
                    "truncated: element of type {kind} claims {n} bytes, {} left",
                    self.data.len() - start
                ),
            ));
        }
        let data = &self.data[start..start + n];
        let at = self.base + start;
        // Elements are padded to 8 bytes, except compressed ones (and the file may end
        // without the padding of its last element).
        let padded = if kind == MI_COMPRESSED {
            n
        } else {
            n.div_ceil(8) * 8
        };
        self.pos = (start + padded).min(self.data.len());
        Ok(Element { kind, data, at })
    }
}

/// Inflate a zlib stream (the contents of a `miCOMPRESSED` element). The output is capped
/// at 1100 times the input (zlib's ratio is at most ≈ 1032), at [`MAX_INFLATED_BYTES`] and
/// at `max_bytes`.
pub fn inflate_zlib(data: &[u8], max_bytes: usize) -> Result<Vec<u8>, String> {
    let ratio = inflation_cap(data.len());
    let limit = ratio.min(max_bytes);
    miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(data, limit).map_err(|e| {
        if e.status == miniz_oxide::inflate::TINFLStatus::HasMoreOutput {
            if limit < ratio {
                format!(
                    "inflates to more than {}, the memory left under the limit (raise it with --max-memory)",
                    crate::limits::human_bytes(limit as u128)
                )
            } else {
                format!(
                    "inflates to more than {}, the most one compressed variable may (1100 times its size, at most {})",
                    crate::limits::human_bytes(limit as u128),
                    crate::limits::human_bytes(MAX_INFLATED_BYTES as u128)
                )
            }
        } else {
            format!("{:?}", e.status)
        }
    })
}

/// The most `compressed` bytes may inflate to: 1100 times (zlib's ratio is at most
/// ≈ 1032), at least 64 KiB, at most [`MAX_INFLATED_BYTES`].
fn inflation_cap(compressed: usize) -> usize {
    compressed
        .saturating_mul(1100)
        .clamp(1 << 16, MAX_INFLATED_BYTES)
}

/// The size a compressed element says it inflates to: the first 8 inflated bytes are the
/// tag of the element inside (`None` if they do not inflate).
fn declared_inflated_size(data: &[u8], big_endian: bool) -> Option<usize> {
    let head = match miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(data, 8) {
        Ok(v) => v,
        Err(e) => e.output,
    };
    if head.len() < 8 {
        return None;
    }
    let word = |b: &[u8]| {
        let b = [b[0], b[1], b[2], b[3]];
        if big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        }
    };
    if word(&head[0..4]) >> 16 != 0 {
        return Some(8);
    }
    Some(8 + word(&head[4..8]) as usize)
}

/// Parse a whole `.mat` file within the memory limit in force
/// ([`crate::limits::max_memory_bytes`]).
pub fn parse(bytes: &[u8]) -> Result<MatFile, MatError> {
    parse_with_limit(bytes, crate::limits::max_memory_bytes())
}

/// Parse a whole `.mat` file, using at most `max_memory_bytes` (the file's own bytes
/// included): what would need more is refused before it is allocated.
pub fn parse_with_limit(bytes: &[u8], max_memory_bytes: usize) -> Result<MatFile, MatError> {
    let top = Ctx {
        path: String::new(),
    };
    let budget = Budget::new(max_memory_bytes);
    budget.charge(&top, 0, bytes.len(), 1, || {
        format!("the file of {} bytes", bytes.len())
    })?;
    if bytes.len() < 128 {
        return Err(top.err(
            bytes.len(),
            format!(
                "not a MATLAB v5 file: {} bytes, shorter than the 128-byte header",
                bytes.len()
            ),
        ));
    }
    let big_endian = match &bytes[126..128] {
        b"IM" => false,
        b"MI" => true,
        other => {
            return Err(top.err(
                126,
                format!(
                    "not a MATLAB v5 file: endian indicator {:?} is neither \"IM\" nor \"MI\" (v7.3 files are HDF5 and not supported)",
                    String::from_utf8_lossy(other)
                ),
            ));
        }
    };
    let header_text = String::from_utf8_lossy(&bytes[..116])
        .trim_end_matches(['\0', ' '])
        .to_string();
    let mut cur = Cursor {
        data: bytes,
        pos: 128,
        big_endian,
        base: 0,
    };
    let mut variables = Vec::new();
    while cur.remaining() > 0 {
        // Trailing zero padding after the last element is tolerated.
        if cur.data[cur.pos..].iter().all(|&b| b == 0) && cur.remaining() < 8 {
            break;
        }
        let el = cur.element(&top)?;
        match el.kind {
            MI_COMPRESSED => {
                // Refuse a variable whose declared size the limit cannot hold before
                // inflating anything; the inflation itself stops at what the limit leaves.
                if let Some(declared) = declared_inflated_size(el.data, big_endian) {
                    budget.charge(&top, el.at, declared, 1, || {
                        format!(
                            "compressed element ({} bytes) declares {declared} bytes inflated, which",
                            el.data.len()
                        )
                    })?;
                    budget.release(declared);
                    let most = inflation_cap(el.data.len());
                    if declared > most {
                        return Err(top.err(
                            el.at,
                            format!(
                                "compressed element ({} bytes) declares {declared} bytes inflated, more than the {most} one compressed variable may inflate to (1100 times its size, at most {})",
                                el.data.len(),
                                crate::limits::human_bytes(MAX_INFLATED_BYTES as u128)
                            ),
                        ));
                    }
                }
                let inflated = inflate_zlib(el.data, budget.left()).map_err(|e| {
                    top.err(
                        el.at,
                        format!(
                            "compressed element ({} bytes) does not inflate: {e}",
                            el.data.len()
                        ),
                    )
                })?;
                budget.charge(&top, el.at, inflated.len(), 1, || "inflating".into())?;
                let mut inner = Cursor {
                    data: &inflated,
                    pos: 0,
                    big_endian,
                    base: 0,
                };
                while inner.remaining() > 0 {
                    let e = inner.element(&top)?;
                    if let Some(v) = top_level(&inner, &e, &top, &budget)? {
                        variables.push(v);
                    }
                }
                budget.release(inflated.len());
            }
            _ => {
                if let Some(v) = top_level(&cur, &el, &top, &budget)? {
                    variables.push(v);
                }
            }
        }
    }
    Ok(MatFile {
        header_text,
        variables,
    })
}

fn top_level(
    cur: &Cursor<'_>,
    el: &Element<'_>,
    ctx: &Ctx,
    budget: &Budget,
) -> Result<Option<(String, MatValue)>, MatError> {
    if el.kind != MI_MATRIX {
        // Other top-level elements carry nothing we read.
        return Ok(None);
    }
    let sub = Cursor {
        data: el.data,
        pos: 0,
        big_endian: cur.big_endian,
        base: el.at,
    };
    budget.charge(ctx, el.at, 1, VALUE_BYTES + STRING_BYTES, || {
        "a variable".into()
    })?;
    let (name, value) = matrix(sub, ctx, 0, Label::Top, budget)?;
    Ok(Some((name, value)))
}

fn numbers_of(
    el: &Element<'_>,
    big_endian: bool,
    ctx: &Ctx,
    budget: &Budget,
) -> Result<Vec<f64>, MatError> {
    let d = el.data;
    macro_rules! conv {
        ($t:ty, $n:expr) => {{
            let width: usize = $n;
            if d.len() % width != 0 {
                return Err(ctx.err(
                    el.at,
                    format!(
                        "{} bytes of data is not a whole number of {}-byte values",
                        d.len(),
                        $n
                    ),
                ));
            }
            budget.charge(ctx, el.at, d.len() / width, 8, || {
                format!("{} numbers (as f64)", d.len() / width)
            })?;
            d.chunks_exact($n)
                .map(|c| {
                    let mut b = [0u8; $n];
                    b.copy_from_slice(c);
                    (if big_endian {
                        <$t>::from_be_bytes(b)
                    } else {
                        <$t>::from_le_bytes(b)
                    }) as f64
                })
                .collect()
        }};
    }
    Ok(match el.kind {
        MI_INT8 => conv!(i8, 1),
        MI_UINT8 => conv!(u8, 1),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        other => {
            return Err(ctx.err(
                el.at,
                format!("data of type {other} where numbers were expected"),
            ));
        }
    })
}

fn text_of(
    el: &Element<'_>,
    big_endian: bool,
    ctx: &Ctx,
    budget: &Budget,
) -> Result<String, MatError> {
    let d = el.data;
    // At most 3 bytes of UTF-8 (a replacement character) per stored byte.
    budget.charge(ctx, el.at, d.len(), 3, || {
        format!("text of {} bytes", d.len())
    })?;
    match el.kind {
        MI_UTF8 | MI_INT8 | MI_UINT8 => Ok(String::from_utf8_lossy(d).into_owned()),
        MI_UTF16 | MI_UINT16 | MI_INT16 => {
            if d.len() % 2 != 0 {
                return Err(ctx.err(el.at, "odd number of bytes in UTF-16 text"));
            }
            let units: Vec<u16> = d
                .chunks_exact(2)
                .map(|c| {
                    if big_endian {
                        u16::from_be_bytes([c[0], c[1]])
                    } else {
                        u16::from_le_bytes([c[0], c[1]])
                    }
                })
                .collect();
            Ok(String::from_utf16_lossy(&units))
        }
        MI_UTF32 | MI_UINT32 | MI_INT32 => {
            if d.len() % 4 != 0 {
                return Err(ctx.err(el.at, "UTF-32 text is not a whole number of 4-byte units"));
            }
            Ok(d.chunks_exact(4)
                .map(|c| {
                    let u = if big_endian {
                        u32::from_be_bytes([c[0], c[1], c[2], c[3]])
                    } else {
                        u32::from_le_bytes([c[0], c[1], c[2], c[3]])
                    };
                    char::from_u32(u).unwrap_or('\u{fffd}')
                })
                .collect())
        }
        other => Err(ctx.err(el.at, format!("text stored as type {other}"))),
    }
}

fn numeric_class(class: u8) -> Option<NumericClass> {
    Some(match class {
        6 => NumericClass::Double,
        7 => NumericClass::Single,
        8 => NumericClass::Int8,
        9 => NumericClass::Uint8,
        10 => NumericClass::Int16,
        11 => NumericClass::Uint16,
        12 => NumericClass::Int32,
        13 => NumericClass::Uint32,
        14 => NumericClass::Int64,
        15 => NumericClass::Uint64,
        _ => return None,
    })
}

/// Where an array sits: its path is built from it (struct fields and cell elements have
/// empty stored names).
#[derive(Clone, Copy)]
enum Label<'n> {
    /// A top-level variable: its stored name.
    Top,
    /// A struct field.
    Field(&'n str),
    /// A cell element (1-based).
    Cell(usize),
}

/// Parse the contents of a `miMATRIX` element; returns the stored name and the value.
fn matrix(
    mut cur: Cursor<'_>,
    parent: &Ctx,
    depth: usize,
    label: Label<'_>,
    budget: &Budget,
) -> Result<(String, MatValue), MatError> {
    if depth > MAX_DEPTH {
        return Err(parent.err(
            cur.offset(),
            format!("structs and cells nested deeper than {MAX_DEPTH} levels"),
        ));
    }
    // An empty miMATRIX is MATLAB's `[]`.
    if cur.data.is_empty() {
        return Ok((
            String::new(),
            MatValue::Numeric(NumericArray {
                class: NumericClass::Double,
                dims: vec![0, 0],
                real: Vec::new(),
                imag: None,
                logical: false,
            }),
        ));
    }
    let be = cur.big_endian;
    let flags_el = cur.element(parent)?;
    if flags_el.kind != MI_UINT32 || flags_el.data.len() < 8 {
        return Err(parent.err(
            flags_el.at,
            "array flags missing (expected an 8-byte miUINT32 element)",
        ));
    }
    let flags = cur.u32_at(&flags_el.data[0..4]);
    let class = (flags & 0xff) as u8;
    let complex = flags & 0x0800 != 0;
    let logical = flags & 0x0200 != 0;
    if class == 17 {
        // mxOPAQUE_CLASS (a MATLAB class object such as a stored `cfit`): flags, name, type
        // and class names and the object's data, with no dimensions. Not decoded; the
        // enclosing miMATRIX's length already bounds it.
        let name = cur
            .element(parent)
            .ok()
            .filter(|e| matches!(e.kind, MI_INT8 | MI_UINT8 | MI_UTF8))
            .map(|e| {
                String::from_utf8_lossy(e.data)
                    .trim_end_matches('\0')
                    .to_string()
            })
            .unwrap_or_default();
        return Ok((name, MatValue::Unsupported { class }));
    }

    let dims_el = cur.element(parent)?;
    if dims_el.kind != MI_INT32 || dims_el.data.len() < 8 || dims_el.data.len() % 4 != 0 {
        return Err(parent.err(
            dims_el.at,
            "dimensions missing (expected at least two miINT32 values)",
        ));
    }
    let mut dims = Vec::with_capacity(dims_el.data.len() / 4);
    for c in dims_el.data.chunks_exact(4) {
        let d = cur.u32_at(c) as i32;
        if d < 0 {
            return Err(parent.err(dims_el.at, format!("negative dimension {d}")));
        }
        dims.push(d as usize);
    }
    let numel = dims
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| parent.err(dims_el.at, "dimensions overflow"))?;

    let name_el = cur.element(parent)?;
    if !matches!(name_el.kind, MI_INT8 | MI_UINT8 | MI_UTF8) {
        return Err(parent.err(name_el.at, "array name missing (expected miINT8)"));
    }
    let stored_name = String::from_utf8_lossy(name_el.data)
        .trim_end_matches('\0')
        .to_string();
    let ctx = Ctx {
        path: match label {
            Label::Top => stored_name.clone(),
            Label::Field(f) if parent.path.is_empty() => f.to_string(),
            Label::Field(f) => format!("{}.{f}", parent.path),
            Label::Cell(k) => format!("{}{{{k}}}", parent.path),
        },
    };

    let value = match class {
        1 => {
            // Cell: numel miMATRIX elements. Each needs at least an 8-byte tag.
            if numel > cur.remaining() / 8 {
                return Err(ctx.err(
                    cur.offset(),
                    format!(
                        "cell of {numel} elements cannot fit in the {} bytes left",
                        cur.remaining()
                    ),
                ));
            }
            budget.charge(&ctx, cur.offset(), numel, VALUE_BYTES, || {
                format!("a cell of {numel} elements")
            })?;
            let mut elements = Vec::with_capacity(numel);
            for k in 0..numel {
                let el = cur.element(&ctx)?;
                if el.kind != MI_MATRIX {
                    return Err(ctx.err(el.at, format!("cell element {} is not a miMATRIX", k + 1)));
                }
                let sub = Cursor {
                    data: el.data,
                    pos: 0,
                    big_endian: be,
                    base: el.at,
                };
                let (_, v) = matrix(sub, &ctx, depth + 1, Label::Cell(k + 1), budget)?;
                elements.push(v);
            }
            MatValue::Cell { dims, elements }
        }
        2 | 3 => {
            if class == 3 {
                // Object: the class name precedes the fields.
                let _class_name = cur.element(&ctx)?;
            }
            let len_el = cur.element(&ctx)?;
            if len_el.kind != MI_INT32 || len_el.data.len() != 4 {
                return Err(ctx.err(
                    len_el.at,
                    "field name length missing (expected one miINT32)",
                ));
            }
            let flen = cur.u32_at(len_el.data) as usize;
            let names_el = cur.element(&ctx)?;
            if !matches!(names_el.kind, MI_INT8 | MI_UINT8 | MI_UTF8) {
                return Err(ctx.err(names_el.at, "field names missing (expected miINT8)"));
            }
            if let Some(names) = names_el.data.len().checked_div(flen) {
                budget.charge(&ctx, names_el.at, names, STRING_BYTES + flen, || {
                    format!("{names} field names")
                })?;
            }
            let fields: Vec<String> = if flen == 0 {
                if !names_el.data.is_empty() {
                    return Err(ctx.err(names_el.at, "field names present with name length 0"));
                }
                Vec::new()
            } else {
                if names_el.data.len() % flen != 0 {
                    return Err(ctx.err(
                        names_el.at,
                        format!(
                            "{} bytes of field names is not a multiple of the name length {flen}",
                            names_el.data.len()
                        ),
                    ));
                }
                names_el
                    .data
                    .chunks_exact(flen)
                    .map(|c| {
                        String::from_utf8_lossy(c)
                            .trim_end_matches('\0')
                            .to_string()
                    })
                    .collect()
            };
            let total = numel
                .checked_mul(fields.len())
                .ok_or_else(|| ctx.err(cur.offset(), "struct size overflows"))?;
            if total > cur.remaining() / 8 {
                return Err(ctx.err(
                    cur.offset(),
                    format!(
                        "struct of {numel} elements × {} fields cannot fit in the {} bytes left",
                        fields.len(),
                        cur.remaining()
                    ),
                ));
            }
            // Each element is a list of its fields' values, even with no fields: a zero-field
            // struct holds no bytes in the file but its elements still take memory.
            let each = fields
                .len()
                .checked_mul(VALUE_BYTES)
                .and_then(|b| b.checked_add(VEC_BYTES))
                .ok_or_else(|| ctx.err(cur.offset(), "struct size overflows"))?;
            budget.charge(&ctx, cur.offset(), numel, each, || {
                format!(
                    "a {} struct ({numel} elements × {} fields)",
                    dims_str(&dims),
                    fields.len()
                )
            })?;
            let mut elements = Vec::with_capacity(numel);
            for k in 0..numel {
                let mut values = Vec::with_capacity(fields.len());
                let base_path = if numel == 1 {
                    ctx.path.clone()
                } else {
                    format!("{}({})", ctx.path, k + 1)
                };
                let ectx = Ctx { path: base_path };
                for f in &fields {
                    let el = cur.element(&ectx)?;
                    if el.kind != MI_MATRIX {
                        return Err(ectx.err(el.at, format!("field `{f}` is not a miMATRIX")));
                    }
                    let sub = Cursor {
                        data: el.data,
                        pos: 0,
                        big_endian: be,
                        base: el.at,
                    };
                    let (_, v) = matrix(sub, &ectx, depth + 1, Label::Field(f), budget)?;
                    values.push(v);
                }
                elements.push(values);
            }
            if class == 3 {
                MatValue::Unsupported { class }
            } else {
                MatValue::Struct(StructArray {
                    dims,
                    fields,
                    elements,
                })
            }
        }
        4 => {
            let el = cur.element(&ctx)?;
            let text = text_of(&el, be, &ctx, budget)?;
            // Multi-row char arrays are stored column-major; rebuild the rows.
            let text = if dims.len() == 2 && dims[0] > 1 && dims[1] > 0 {
                let n = text.chars().count();
                budget.charge(&ctx, el.at, n, 8, || format!("{n} characters"))?;
                let chars: Vec<char> = text.chars().collect();
                if chars.len() == numel {
                    let (r, c) = (dims[0], dims[1]);
                    (0..r)
                        .map(|i| (0..c).map(|j| chars[j * r + i]).collect::<String>())
                        .collect::<Vec<_>>()
                        .join("\n")
                } else {
                    text
                }
            } else {
                text
            };
            MatValue::Char { dims, text }
        }
        6..=15 => {
            let Some(nclass) = numeric_class(class) else {
                return Err(ctx.err(flags_el.at, format!("unknown numeric class {class}")));
            };
            let re_el = cur.element(&ctx)?;
            let real = numbers_of(&re_el, be, &ctx, budget)?;
            if real.len() != numel {
                return Err(ctx.err(
                    re_el.at,
                    format!(
                        "{} values stored for a {} array ({numel} elements)",
                        real.len(),
                        dims_str(&dims)
                    ),
                ));
            }
            let imag = if complex {
                let im_el = cur.element(&ctx)?;
                let im = numbers_of(&im_el, be, &ctx, budget)?;
                if im.len() != numel {
                    return Err(ctx.err(
                        im_el.at,
                        format!("{} imaginary values for {numel} elements", im.len()),
                    ));
                }
                Some(im)
            } else {
                None
            };
            MatValue::Numeric(NumericArray {
                class: nclass,
                dims,
                real,
                imag,
                logical,
            })
        }
        5 | 16 | 17 => MatValue::Unsupported { class },
        other => {
            return Err(ctx.err(flags_el.at, format!("unknown array class {other}")));
        }
    };
    Ok((stored_name, value))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A minimal MAT v5 writer for tests (uncompressed or compressed, either byte order).
    pub struct Writer {
        pub big_endian: bool,
    }

    impl Writer {
        fn u32b(&self, x: u32) -> [u8; 4] {
            if self.big_endian {
                x.to_be_bytes()
            } else {
                x.to_le_bytes()
            }
        }

        pub fn element(&self, kind: u32, data: &[u8]) -> Vec<u8> {
            let mut out = Vec::new();
            out.extend(self.u32b(kind));
            out.extend(self.u32b(data.len() as u32));
            out.extend(data);
            while out.len() % 8 != 0 {
                out.push(0);
            }
            out
        }

        fn header_elements(&self, class: u8, dims: &[i32], name: &str) -> Vec<u8> {
            let mut flags = Vec::new();
            flags.extend(self.u32b(class as u32));
            flags.extend(self.u32b(0));
            let mut d = Vec::new();
            for &x in dims {
                d.extend(self.u32b(x as u32));
            }
            let mut out = self.element(MI_UINT32, &flags);
            out.extend(self.element(MI_INT32, &d));
            out.extend(self.element(MI_INT8, name.as_bytes()));
            out
        }

        pub fn doubles(&self, name: &str, dims: &[i32], values: &[f64]) -> Vec<u8> {
            let mut body = self.header_elements(6, dims, name);
            let mut data = Vec::new();
            for v in values {
                data.extend(if self.big_endian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                });
            }
            body.extend(self.element(MI_DOUBLE, &data));
            self.element(MI_MATRIX, &body)
        }

        /// A double array stored as miUINT8, as MATLAB does for small whole numbers.
        pub fn doubles_as_u8(&self, name: &str, values: &[u8]) -> Vec<u8> {
            let mut body = self.header_elements(6, &[1, values.len() as i32], name);
            body.extend(self.element(MI_UINT8, values));
            self.element(MI_MATRIX, &body)
        }

        pub fn text(&self, name: &str, s: &str) -> Vec<u8> {
            let mut body = self.header_elements(4, &[1, s.len() as i32], name);
            body.extend(self.element(MI_UTF8, s.as_bytes()));
            self.element(MI_MATRIX, &body)
        }

        /// A struct array; `elements[k]` holds the encoded field values (names ignored).
        pub fn structure(
            &self,
            name: &str,
            dims: &[i32],
            fields: &[&str],
            elements: &[Vec<Vec<u8>>],
        ) -> Vec<u8> {
            let mut body = self.header_elements(2, dims, name);
            let flen = fields.iter().map(|f| f.len()).max().unwrap_or(0) + 1;
            body.extend(self.element(MI_INT32, &self.u32b(flen as u32)));
            let mut names = Vec::new();
            for f in fields {
                let mut b = f.as_bytes().to_vec();
                b.resize(flen, 0);
                names.extend(b);
            }
            body.extend(self.element(MI_INT8, &names));
            for e in elements {
                for v in e {
                    body.extend(v);
                }
            }
            self.element(MI_MATRIX, &body)
        }

        pub fn file(&self, elements: &[Vec<u8>], compress: bool) -> Vec<u8> {
            let mut out = vec![b' '; 116];
            out[..20].copy_from_slice(b"MATLAB 5.0 MAT-file,");
            out.extend([0u8; 8]);
            if self.big_endian {
                out.extend([0x01, 0x00]);
                out.extend(b"MI");
            } else {
                out.extend([0x00, 0x01]);
                out.extend(b"IM");
            }
            for e in elements {
                if compress {
                    let z = miniz_oxide::deflate::compress_to_vec_zlib(e, 6);
                    out.extend(self.u32b(MI_COMPRESSED));
                    out.extend(self.u32b(z.len() as u32));
                    out.extend(z);
                } else {
                    out.extend(e);
                }
            }
            out
        }
    }

    fn sample(w: &Writer) -> Vec<Vec<u8>> {
        let raw = |c: &[f64]| {
            vec![
                w.doubles("", &[1, c.len() as i32], c),
                w.doubles("", &[1, 4], &[0.1, 1.1, 2.1, 3.1]),
            ]
        };
        let rawdata = w.structure(
            "",
            &[1, 2],
            &["counts", "Ip"],
            &[raw(&[1.0, 2.0, 3.0, 4.0]), raw(&[5.0, 6.0, 7.0, 8.0])],
        );
        let lp = w.structure(
            "",
            &[1, 1],
            &["bkg", "rawdata"],
            &[vec![w.doubles("", &[1, 1], &[6e-13]), rawdata]],
        );
        let meas = w.structure(
            "meas",
            &[1, 1],
            &["psu", "tilt", "loop"],
            &[vec![
                w.text("", "deltafine"),
                w.doubles_as_u8("", &[200]),
                lp,
            ]],
        );
        vec![meas, w.doubles("x", &[2, 1], &[1.5, -2.5])]
    }

    #[test]
    fn reads_nested_structs_in_every_encoding() {
        for big_endian in [false, true] {
            for compress in [false, true] {
                let w = Writer { big_endian };
                let f = parse(&w.file(&sample(&w), compress)).unwrap();
                assert_eq!(f.variables.len(), 2);
                let meas = f.get("meas").unwrap();
                assert_eq!(meas.field("psu").unwrap().text(), Some("deltafine"));
                assert_eq!(meas.field("tilt").unwrap().numbers(), Some(&[200.0][..]));
                let lp = meas.field("loop").unwrap();
                let rd = lp.field("rawdata").unwrap();
                assert_eq!(rd.numel(), 2);
                assert_eq!(
                    rd.field_at(1, "counts").unwrap().numbers(),
                    Some(&[5.0, 6.0, 7.0, 8.0][..])
                );
                assert_eq!(f.get("x").unwrap().numbers(), Some(&[1.5, -2.5][..]));
            }
        }
    }

    #[test]
    fn an_opaque_field_is_unsupported_not_an_error() {
        // A struct field holding a MATLAB object (class 17): flags, name, type and class
        // names, then the object's data, without dimensions.
        let w = Writer { big_endian: false };
        let mut flags = Vec::new();
        flags.extend(17u32.to_le_bytes());
        flags.extend(0u32.to_le_bytes());
        let mut body = w.element(MI_UINT32, &flags);
        body.extend(w.element(MI_INT8, b""));
        body.extend(w.element(MI_INT8, b"MCOS"));
        body.extend(w.element(MI_INT8, b"cfit"));
        body.extend(w.doubles("", &[1, 2], &[1.0, 2.0]));
        let opaque = w.element(MI_MATRIX, &body);
        let data = w.structure(
            "data",
            &[1, 1],
            &["dK", "fitresult", "cutoff"],
            &[vec![
                w.doubles("", &[1, 1], &[-0.5]),
                opaque,
                w.doubles("", &[1, 1], &[6.0]),
            ]],
        );
        let f = parse(&w.file(&[data], true)).unwrap();
        let d = f.get("data").unwrap();
        assert_eq!(
            d.field("fitresult"),
            Some(&MatValue::Unsupported { class: 17 })
        );
        assert_eq!(d.field("cutoff").unwrap().numbers(), Some(&[6.0][..]));
    }

    #[test]
    fn truncation_and_corruption_are_errors_with_a_path() {
        let w = Writer { big_endian: false };
        let good = w.file(&sample(&w), false);
        assert!(
            parse(&good[..100])
                .unwrap_err()
                .message
                .contains("128-byte header")
        );
        // Cut inside the struct.
        let e = parse(&good[..good.len() - 150]).unwrap_err();
        assert!(e.message.contains("truncated"), "{e}");
        // Corrupt the endian indicator.
        let mut bad = good.clone();
        bad[126] = b'X';
        assert!(parse(&bad).unwrap_err().message.contains("endian"));
        // Claim a wrong number of values for a field: the path names it.
        let rawdata_bad = w.structure(
            "",
            &[1, 1],
            &["counts"],
            &[vec![{
                // dims say 1×4 but 3 doubles stored
                let mut body = w.header_elements(6, &[1, 4], "");
                let data: Vec<u8> = [1.0f64, 2.0, 3.0]
                    .iter()
                    .flat_map(|v| v.to_le_bytes())
                    .collect();
                body.extend(w.element(MI_DOUBLE, &data));
                w.element(MI_MATRIX, &body)
            }]],
        );
        let meas = w.structure("meas", &[1, 1], &["rawdata"], &[vec![rawdata_bad]]);
        let e = parse(&w.file(&[meas], true)).unwrap_err();
        assert_eq!(e.path, "meas.rawdata.counts");
        assert!(e.message.contains("3 values stored for a 1×4 array"), "{e}");
        // Corrupt compressed data.
        let mut z = w.file(&sample(&w), true);
        let n = z.len();
        for b in &mut z[n - 40..n - 20] {
            *b ^= 0x5a;
        }
        assert!(parse(&z).is_err());
        // A struct claiming a billion elements is refused before allocating.
        let huge = w.structure("h", &[1_000_000, 1000], &["a"], &[]);
        let e = parse(&w.file(&[huge], false)).unwrap_err();
        assert!(e.message.contains("cannot fit"), "{e}");
    }

    /// The hostile files of issue 18, built in memory (the CLI tests write them to disk and
    /// measure the peak RSS of `echolock fourpoint` on them).
    pub mod hostile {
        use super::*;

        /// A file whose one compressed variable is a `uint8` array of `n` zero bytes
        /// (a double array stored as miUINT8): ~1 MB for n = 1 GiB.
        pub fn inflation_bomb(name: &str, n: usize) -> Vec<u8> {
            let w = Writer { big_endian: false };
            // Header elements, then the miUINT8 tag, then n zero bytes, streamed into the
            // compressor so the n bytes are never held.
            let mut body = w.header_elements(6, &[n as i32, 1], name);
            body.extend(MI_UINT8.to_le_bytes());
            body.extend((n as u32).to_le_bytes());
            let total = body.len() + n.div_ceil(8) * 8;
            let mut head = MI_MATRIX.to_le_bytes().to_vec();
            head.extend((total as u32).to_le_bytes());
            head.extend(&body);
            let z = deflate_with_zeros(&head, total + 8 - head.len());
            let mut out = w.file(&[], false);
            out.extend(MI_COMPRESSED.to_le_bytes());
            out.extend((z.len() as u32).to_le_bytes());
            out.extend(z);
            out
        }

        fn deflate_with_zeros(head: &[u8], zeros: usize) -> Vec<u8> {
            use miniz_oxide::deflate::core::{
                CompressorOxide, TDEFLFlush, TDEFLStatus, compress,
                create_comp_flags_from_zip_params,
            };
            let flags = create_comp_flags_from_zip_params(6, 1, 0);
            let mut c = CompressorOxide::new(flags);
            let mut out = Vec::new();
            let mut buf = vec![0u8; 1 << 16];
            let zero = vec![0u8; 1 << 20];
            let mut feed = |input: &[u8], flush: TDEFLFlush, out: &mut Vec<u8>| {
                let mut input = input;
                loop {
                    let (st, used, made) = compress(&mut c, input, &mut buf, flush);
                    out.extend(&buf[..made]);
                    input = &input[used..];
                    if st == TDEFLStatus::Done || (input.is_empty() && made < buf.len()) {
                        break;
                    }
                    assert!(st != TDEFLStatus::BadParam);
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

        /// An uncompressed struct with no fields of `rows × cols` elements.
        pub fn zero_field_struct(rows: i32, cols: i32) -> Vec<u8> {
            let w = Writer { big_endian: false };
            let mut body = w.header_elements(2, &[rows, cols], "meas");
            body.extend(w.element(MI_INT32, &1u32.to_le_bytes()));
            body.extend(w.element(MI_INT8, b""));
            w.file(&[w.element(MI_MATRIX, &body)], false)
        }

        #[test]
        fn an_inflation_bomb_is_refused_before_inflating() {
            let bomb = inflation_bomb("meas", 1 << 30);
            assert!(bomb.len() < 1_200_000, "{} bytes", bomb.len());
            let e = parse(&bomb).unwrap_err();
            assert!(e.message.contains("memory limit"), "{e}");
            assert!(e.message.contains("1073741"), "{e}");
            // A variable that fits the limit when inflated, but not once its bytes are
            // numbers (8 bytes each), is refused before conversion.
            let small = inflation_bomb("x", 40 << 20);
            let e = parse_with_limit(&small, 200 << 20).unwrap_err();
            assert!(e.message.contains("numbers (as f64)"), "{e}");
            // The same with room enough reads.
            let f = parse_with_limit(&small, 400 << 20).unwrap();
            assert_eq!(f.get("x").unwrap().numel(), 40 << 20);
        }

        #[test]
        fn a_lying_declared_size_still_stops_at_the_limit() {
            // Declare 16 bytes, inflate to 8 MiB: the inflation stops at the limit.
            let w = Writer { big_endian: false };
            let mut head = MI_MATRIX.to_le_bytes().to_vec();
            head.extend(16u32.to_le_bytes());
            let z = deflate_with_zeros(&head, 8 << 20);
            let mut f = w.file(&[], false);
            f.extend(MI_COMPRESSED.to_le_bytes());
            f.extend((z.len() as u32).to_le_bytes());
            f.extend(z);
            let e = parse_with_limit(&f, 1 << 20).unwrap_err();
            assert!(e.message.contains("memory left under the limit"), "{e}");
        }

        #[test]
        fn zero_field_structs_are_bounded() {
            let f = zero_field_struct(100_000_000, 1);
            assert!(f.len() <= 208, "{} bytes", f.len());
            let e = parse(&f).unwrap_err();
            assert!(e.message.contains("100000000×1 struct"), "{e}");
            assert!(e.message.contains("memory limit"), "{e}");
            let e = parse(&zero_field_struct(i32::MAX, i32::MAX)).unwrap_err();
            assert!(
                e.message.contains("memory limit") || e.message.contains("overflow"),
                "{e}"
            );
            // A small one reads.
            let ok = parse(&zero_field_struct(3, 1)).unwrap();
            assert_eq!(ok.get("meas").unwrap().numel(), 3);
        }

        #[test]
        fn cells_and_text_are_charged() {
            let w = Writer { big_endian: false };
            let long = "x".repeat(10_000);
            let f = w.file(&[w.text("t", &long)], true);
            assert!(parse_with_limit(&f, 20_000).is_err());
            assert!(parse_with_limit(&f, 100_000).is_ok());
        }
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        fn valid_file(big_endian: bool, compress: bool) -> Vec<u8> {
            let w = Writer { big_endian };
            w.file(&sample(&w), compress)
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(2000))]

            /// Any byte string: a value or an error, never a panic.
            #[test]
            fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..3000)) {
                let _ = parse(&bytes);
            }

            /// A valid header followed by arbitrary bytes.
            #[test]
            fn arbitrary_elements_never_panic(
                tail in proptest::collection::vec(any::<u8>(), 0..3000),
                big_endian in any::<bool>(),
            ) {
                let mut b = valid_file(big_endian, false)[..128].to_vec();
                b.extend(tail);
                let _ = parse(&b);
            }

            /// Mutations of valid files (bytes replaced, truncation), compressed or not.
            #[test]
            fn mutated_files_never_panic(
                edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..12),
                cut in any::<usize>(),
                big_endian in any::<bool>(),
                compress in any::<bool>(),
            ) {
                let mut b = valid_file(big_endian, compress);
                for (i, v) in edits {
                    let n = b.len();
                    b[128 + i % (n - 128)] = v;
                }
                let keep = 128 + cut % (b.len() - 127);
                b.truncate(keep);
                match parse(&b) {
                    Ok(f) => { let _ = f.variables.len(); }
                    Err(e) => prop_assert!(!e.message.is_empty()),
                }
            }
        }
    }
}
