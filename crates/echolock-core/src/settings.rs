//! Settings, defined once: [`settings!`](crate::settings) declares a settings struct whose
//! fields carry their unit, their default and their valid range, and generates from that
//! one declaration
//!
//! * the struct, with `Default` and (feature `serde`) `Serialize`/`Deserialize` in the
//!   shape of the configuration file's section (unknown keys refused);
//! * [`Key`] tables (`KEYS`): name, unit, what the value takes, the allowed range in words,
//!   the doc comment, and whether a change restarts the method;
//! * key/value access by text (`set_text`, `write_text`), which the board protocol and the
//!   command line use;
//! * `validate`, which checks every field against its range and names it in the refusal.
//!
//! Cross-field rules (a maximum above a minimum, a gain below the stability limit) and
//! derived coefficients stay with the block that needs them (`*Config::new`).
//!
//! [`choice!`](crate::choice) declares the enums of settings that take one of a few words
//! (`averaging = boxcar | lowpass`).

/// A setting that was refused: its name, the offending value and what is allowed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettingError {
    /// Name of the setting, as in the configuration file (e.g. `time_constant_s`).
    pub setting: &'static str,
    /// The value given.
    pub value: f32,
    /// What is allowed, in words (e.g. `must be > 0 (s)`).
    pub allowed: &'static str,
    /// A computed limit the value had to respect, if any (e.g. the largest stable gain).
    pub limit: Option<f32>,
}

impl SettingError {
    /// A refusal of `setting = value`, which `allowed` explains.
    pub const fn new(setting: &'static str, value: f32, allowed: &'static str) -> Self {
        SettingError {
            setting,
            value,
            allowed,
            limit: None,
        }
    }

    /// The same refusal with the computed limit attached.
    pub const fn with_limit(mut self, limit: f32) -> Self {
        self.limit = Some(limit);
        self
    }
}

impl core::fmt::Display for SettingError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "`{}` = {}: {}", self.setting, self.value, self.allowed)?;
        if let Some(l) = self.limit {
            write!(f, " (limit {l})")?;
        }
        Ok(())
    }
}

impl core::error::Error for SettingError {}

/// `Ok(())` if `value` is finite and strictly positive.
pub fn positive(
    setting: &'static str,
    value: f32,
    allowed: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}

/// `Ok(())` if `value` is finite and ≥ 0.
pub fn non_negative(
    setting: &'static str,
    value: f32,
    allowed: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}

/// `Ok(())` if `value` is finite.
pub fn finite(
    setting: &'static str,
    value: f32,
    allowed: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}

/// `Ok(())` if `value` is finite and in `[lo, hi]`.
pub fn in_range(
    setting: &'static str,
    value: f32,
    lo: f32,
    hi: f32,
    allowed: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}

/// `Ok(())` if `value` is finite and in `(lo, hi]`.
pub fn in_open_closed(
    setting: &'static str,
    value: f32,
    lo: f32,
    hi: f32,
    allowed: &'static str,
) -> Result<(), SettingError> {
    if value.is_finite() && value > lo && value <= hi {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}

/// `Ok(())` if `value` is > 0 and not NaN: a pole frequency, where `inf` means no pole.
pub fn pole(setting: &'static str, value: f32, allowed: &'static str) -> Result<(), SettingError> {
    if value > 0.0 && !value.is_nan() {
        Ok(())
    } else {
        Err(SettingError::new(setting, value, allowed))
    }
}

/// The type of a setting's value: how it is written as text, parsed back, and shown in a
/// refusal. Implemented for `f32`, `u32`, `bool` and every [`choice!`](crate::choice) enum.
pub trait SettingValue: Copy + PartialEq {
    /// What the text form takes, in words (`a number`, `true or false`, `boxcar | lowpass`).
    const TAKES: &'static str;
    /// The value of `text` (surrounding blanks ignored), or `None` if it is not one.
    fn parse_text(text: &str) -> Option<Self>;
    /// The text form, as [`Self::parse_text`] reads it.
    fn write_text(&self, w: &mut dyn core::fmt::Write) -> core::fmt::Result;
    /// The value as a number, for a refusal (a choice: its position).
    fn as_f32(&self) -> f32;
}

impl SettingValue for f32 {
    const TAKES: &'static str = "a number";
    fn parse_text(text: &str) -> Option<Self> {
        text.trim().parse().ok()
    }
    /// The shortest text that reads back to the same value, with an exponent for very small
    /// and very large magnitudes (`1e-13`, not thirteen zeros).
    fn write_text(&self, w: &mut dyn core::fmt::Write) -> core::fmt::Result {
        write!(w, "{self:?}")
    }
    fn as_f32(&self) -> f32 {
        *self
    }
}

impl SettingValue for u32 {
    const TAKES: &'static str = "a whole number ≥ 0";
    fn parse_text(text: &str) -> Option<Self> {
        text.trim().parse().ok()
    }
    fn write_text(&self, w: &mut dyn core::fmt::Write) -> core::fmt::Result {
        write!(w, "{self}")
    }
    fn as_f32(&self) -> f32 {
        *self as f32
    }
}

impl SettingValue for bool {
    const TAKES: &'static str = "true or false";
    fn parse_text(text: &str) -> Option<Self> {
        match text.trim() {
            "true" | "on" | "1" => Some(true),
            "false" | "off" | "0" => Some(false),
            _ => None,
        }
    }
    fn write_text(&self, w: &mut dyn core::fmt::Write) -> core::fmt::Result {
        write!(w, "{self}")
    }
    fn as_f32(&self) -> f32 {
        if *self { 1.0 } else { 0.0 }
    }
}

impl SettingValue for Option<f32> {
    const TAKES: &'static str = "a number, or none";
    fn parse_text(text: &str) -> Option<Self> {
        match text.trim() {
            "none" => Some(None),
            t => t.parse().ok().map(Some),
        }
    }
    fn write_text(&self, w: &mut dyn core::fmt::Write) -> core::fmt::Result {
        match self {
            Some(x) => write!(w, "{x:?}"),
            None => w.write_str("none"),
        }
    }
    fn as_f32(&self) -> f32 {
        self.unwrap_or(f32::NAN)
    }
}

/// What one setting is: the row of a settings struct's `KEYS` table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Key {
    /// The key: the field's name, with its unit (`sawtooth_frequency_hz`).
    pub name: &'static str,
    /// The unit (`Hz`; empty for a ratio, a count or a choice).
    pub unit: &'static str,
    /// What the text form takes (`a number`, `boxcar | lowpass`).
    pub takes: &'static str,
    /// The valid range in words (`must be > 0 (Hz)`; empty when any value of the type is).
    pub allowed: &'static str,
    /// The field's doc comment.
    pub doc: &'static str,
    /// A change restarts the method from its initial state (it changes the sampling or the
    /// meaning of the state); otherwise the method keeps its state.
    pub restarts: bool,
}

/// Why `key = text` could not be set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SetError {
    /// No such key.
    UnknownKey,
    /// The text is not a value of the key's type; what the key takes.
    BadValue(&'static str),
}

/// Look `key` up in `keys`.
pub fn find_key<'k>(keys: &'k [Key], key: &str) -> Option<&'k Key> {
    keys.iter().find(|k| k.name == key)
}

#[doc(hidden)]
pub fn __set<T: SettingValue>(field: &mut T, text: &str) -> Result<(), SetError> {
    match T::parse_text(text) {
        Some(v) => {
            *field = v;
            Ok(())
        }
        None => Err(SetError::BadValue(T::TAKES)),
    }
}

/// The check of one field against its declared range, and the range in words. Used by
/// [`settings!`](crate::settings); the forms are `any`, `finite`, `positive`, `non_negative`,
/// `pole`, `closed(lo, hi)`, `open_closed(lo, hi)` and `int(lo, hi)`.
#[doc(hidden)]
#[macro_export]
macro_rules! __setting_range {
    (check, $key:expr, $v:expr, $unit:literal, any) => {
        Ok::<(), $crate::settings::SettingError>(())
    };
    (allowed, $unit:literal, any) => {
        ""
    };
    (check, $key:expr, $v:expr, $unit:literal, finite) => {
        $crate::settings::finite($key, $v, $crate::__setting_range!(allowed, $unit, finite))
    };
    (allowed, $unit:literal, finite) => {
        concat!("must be finite (", $unit, ")")
    };
    (check, $key:expr, $v:expr, $unit:literal, positive) => {
        $crate::settings::positive($key, $v, $crate::__setting_range!(allowed, $unit, positive))
    };
    (allowed, $unit:literal, positive) => {
        concat!("must be > 0 (", $unit, ")")
    };
    (check, $key:expr, $v:expr, $unit:literal, non_negative) => {
        $crate::settings::non_negative(
            $key,
            $v,
            $crate::__setting_range!(allowed, $unit, non_negative),
        )
    };
    (allowed, $unit:literal, non_negative) => {
        concat!("must be ≥ 0 (", $unit, ")")
    };
    (check, $key:expr, $v:expr, $unit:literal, pole) => {
        $crate::settings::pole($key, $v, $crate::__setting_range!(allowed, $unit, pole))
    };
    (allowed, $unit:literal, pole) => {
        concat!("must be > 0 (", $unit, "), or inf for no pole")
    };
    (check, $key:expr, $v:expr, $unit:literal, closed($lo:literal, $hi:literal)) => {
        $crate::settings::in_range(
            $key,
            $v,
            $lo as f32,
            $hi as f32,
            $crate::__setting_range!(allowed, $unit, closed($lo, $hi)),
        )
    };
    (allowed, $unit:literal, closed($lo:literal, $hi:literal)) => {
        concat!(
            "must be in [",
            stringify!($lo),
            ", ",
            stringify!($hi),
            "] (",
            $unit,
            ")"
        )
    };
    (check, $key:expr, $v:expr, $unit:literal, open_closed($lo:literal, $hi:literal)) => {
        $crate::settings::in_open_closed(
            $key,
            $v,
            $lo as f32,
            $hi as f32,
            $crate::__setting_range!(allowed, $unit, open_closed($lo, $hi)),
        )
    };
    (allowed, $unit:literal, open_closed($lo:literal, $hi:literal)) => {
        concat!(
            "must be in (",
            stringify!($lo),
            ", ",
            stringify!($hi),
            "] (",
            $unit,
            ")"
        )
    };
    (check, $key:expr, $v:expr, $unit:literal, int($lo:literal, $hi:literal)) => {
        $crate::settings::in_range(
            $key,
            $v,
            $lo as f32,
            $hi as f32,
            $crate::__setting_range!(allowed, $unit, int($lo, $hi)),
        )
    };
    (allowed, $unit:literal, int($lo:literal, $hi:literal)) => {
        concat!(
            "must be a whole number in [",
            stringify!($lo),
            ", ",
            stringify!($hi),
            "]"
        )
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __setting_flag {
    (restart) => {
        true
    };
}

/// Serde derives for a [`settings!`](crate::settings) struct, when `echolock-core` is built
/// with its `serde` feature.
#[cfg(feature = "serde")]
#[doc(hidden)]
#[macro_export]
macro_rules! __settings_serde {
    ($($item:tt)*) => {
        #[derive($crate::__serde::Serialize, $crate::__serde::Deserialize)]
        #[serde(crate = "echolock_core::__serde", default, deny_unknown_fields)]
        $($item)*
    };
}

#[cfg(not(feature = "serde"))]
#[doc(hidden)]
#[macro_export]
macro_rules! __settings_serde {
    ($($item:tt)*) => {
        $($item)*
    };
}

/// Serde for a [`choice!`](crate::choice) enum: its word in human-readable formats (TOML,
/// JSON: as in the configuration file), its position as a `u8` in compact ones (postcard:
/// one byte on the wire and in flash).
#[cfg(feature = "serde")]
#[doc(hidden)]
#[macro_export]
macro_rules! __choice_serde {
    ($name:ident) => {
        impl $crate::__serde::Serialize for $name {
            fn serialize<S: $crate::__serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                if s.is_human_readable() {
                    s.serialize_str(self.word())
                } else {
                    s.serialize_u8(*self as u8)
                }
            }
        }
        impl<'de> $crate::__serde::Deserialize<'de> for $name {
            fn deserialize<D: $crate::__serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                struct Words;
                impl $crate::__serde::de::Visitor<'_> for Words {
                    type Value = $name;
                    fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                        f.write_str(<$name as $crate::settings::SettingValue>::TAKES)
                    }
                    fn visit_str<E: $crate::__serde::de::Error>(self, v: &str) -> Result<$name, E> {
                        <$name as $crate::settings::SettingValue>::parse_text(v).ok_or_else(|| {
                            E::custom(core::format_args!(
                                "`{}` is not one of {}",
                                v,
                                <$name as $crate::settings::SettingValue>::TAKES
                            ))
                        })
                    }
                    fn visit_u64<E: $crate::__serde::de::Error>(self, v: u64) -> Result<$name, E> {
                        $name::ALL.get(v as usize).copied().ok_or_else(|| {
                            E::custom(core::format_args!(
                                "{} is not the position of one of {}",
                                v,
                                <$name as $crate::settings::SettingValue>::TAKES
                            ))
                        })
                    }
                }
                if d.is_human_readable() {
                    d.deserialize_str(Words)
                } else {
                    d.deserialize_u8(Words)
                }
            }
        }
    };
}

#[cfg(not(feature = "serde"))]
#[doc(hidden)]
#[macro_export]
macro_rules! __choice_serde {
    ($name:ident) => {};
}

/// Declare a settings struct: every field with its type, default, unit and range, and
/// optionally `restart` (a change restarts the method). See the [module](crate::settings).
///
/// ```
/// echolock_core::settings! {
///     /// A low-pass.
///     pub struct LowpassSettings {
///         /// Time constant (s).
///         time_constant_s: f32 = 1.0, "s", positive, restart;
///         /// Enabled.
///         enabled: bool = true, "", any;
///     }
/// }
/// let mut s = LowpassSettings::default();
/// s.set_text("time_constant_s", "0.5").unwrap();
/// assert_eq!(s.time_constant_s, 0.5);
/// s.time_constant_s = -1.0;
/// assert_eq!(s.validate().unwrap_err().setting, "time_constant_s");
/// assert_eq!(LowpassSettings::KEYS[0].allowed, "must be > 0 (s)");
/// ```
#[macro_export]
macro_rules! settings {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $field:ident : $ty:ty = $default:expr, $unit:literal,
                    $range:ident $(($($rarg:literal),*))? $(, $flag:ident)* ;
            )*
        }
    ) => {
        $crate::__settings_serde! {
            $(#[$meta])*
            #[derive(Clone, Copy, Debug, PartialEq)]
            $vis struct $name {
                $(
                    $(#[doc = $doc])*
                    pub $field: $ty,
                )*
            }
        }

        impl Default for $name {
            fn default() -> Self {
                $name { $($field: $default,)* }
            }
        }

        impl $name {
            /// Every key of these settings, in declaration order.
            pub const KEYS: &'static [$crate::settings::Key] = &[
                $(
                    $crate::settings::Key {
                        name: stringify!($field),
                        unit: $unit,
                        takes: <$ty as $crate::settings::SettingValue>::TAKES,
                        allowed: $crate::__setting_range!(allowed, $unit, $range $(($($rarg),*))?),
                        doc: concat!($($doc),*),
                        restarts: false $(|| $crate::__setting_flag!($flag))*,
                    },
                )*
            ];

            /// Check every field against its declared range; the refusal names the field.
            pub fn validate(&self) -> Result<(), $crate::settings::SettingError> {
                $(
                    $crate::__setting_range!(
                        check,
                        stringify!($field),
                        $crate::settings::SettingValue::as_f32(&self.$field),
                        $unit,
                        $range $(($($rarg),*))?
                    )?;
                )*
                Ok(())
            }

            /// Set `key` from its text form. Nothing is validated beyond the type.
            pub fn set_text(
                &mut self,
                key: &str,
                text: &str,
            ) -> Result<(), $crate::settings::SetError> {
                match key {
                    $(stringify!($field) => $crate::settings::__set(&mut self.$field, text),)*
                    _ => Err($crate::settings::SetError::UnknownKey),
                }
            }

            /// Write the text form of `key`'s value; `None` for an unknown key.
            pub fn write_text(
                &self,
                key: &str,
                w: &mut dyn core::fmt::Write,
            ) -> Option<core::fmt::Result> {
                match key {
                    $(stringify!($field) => Some(
                        $crate::settings::SettingValue::write_text(&self.$field, w)
                    ),)*
                    _ => None,
                }
            }

            /// Whether going from `self` to `new` changes a field marked `restart`.
            pub fn restarts(&self, new: &Self) -> bool {
                $(
                    (false $(|| $crate::__setting_flag!($flag))*
                        && self.$field != new.$field) ||
                )* false
            }
        }
    };
}

/// Declare the enum of a setting that takes one of a few words.
///
/// ```
/// echolock_core::choice! {
///     /// How to average.
///     pub enum Smoothing {
///         /// None.
///         Off = "off",
///         /// A boxcar.
///         Boxcar = "boxcar",
///     }
/// }
/// use echolock_core::settings::SettingValue;
/// assert_eq!(Smoothing::parse_text("boxcar"), Some(Smoothing::Boxcar));
/// assert_eq!(Smoothing::TAKES, "off | boxcar");
/// ```
#[macro_export]
macro_rules! choice {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $variant:ident = $word:literal,
            )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        $vis enum $name {
            $(
                $(#[doc = $doc])*
                $variant,
            )+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The word for this value, as in the configuration file.
            pub const fn word(self) -> &'static str {
                match self {
                    $($name::$variant => $word,)+
                }
            }
        }

        impl $crate::settings::SettingValue for $name {
            const TAKES: &'static str = $crate::__choice_takes!($($word),+);
            fn parse_text(text: &str) -> Option<Self> {
                match text.trim() {
                    $($word => Some($name::$variant),)+
                    _ => None,
                }
            }
            fn write_text(&self, w: &mut dyn core::fmt::Write) -> core::fmt::Result {
                w.write_str(self.word())
            }
            fn as_f32(&self) -> f32 {
                *self as u32 as f32
            }
        }

        $crate::__choice_serde!($name);
    };
}

#[doc(hidden)]
#[macro_export]
macro_rules! __choice_takes {
    ($first:literal $(, $rest:literal)*) => {
        concat!($first $(, " | ", $rest)*)
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::choice! {
        /// Test choice.
        pub enum Colour {
            /// Red.
            Red = "red",
            /// Green.
            Green = "green",
        }
    }

    crate::settings! {
        /// Test settings.
        pub struct Demo {
            /// A rate (Hz).
            rate_hz: f32 = 5.0, "Hz", positive, restart;
            /// A count.
            count: u32 = 3, "", int(1, 10);
            /// A colour.
            colour: Colour = Colour::Green, "", any;
            /// A fraction.
            fraction: f32 = 0.5, "", closed(0, 1);
            /// A flag.
            flag: bool = false, "", any;
        }
    }

    #[test]
    fn keys_text_and_validation() {
        let mut d = Demo::default();
        assert_eq!(Demo::KEYS.len(), 5);
        assert_eq!(Demo::KEYS[0].name, "rate_hz");
        assert_eq!(Demo::KEYS[0].allowed, "must be > 0 (Hz)");
        assert!(Demo::KEYS[0].restarts && !Demo::KEYS[1].restarts);
        assert_eq!(Demo::KEYS[1].allowed, "must be a whole number in [1, 10]");
        assert_eq!(Demo::KEYS[2].takes, "red | green");
        assert_eq!(Demo::KEYS[3].allowed, "must be in [0, 1] ()");
        assert_eq!(Demo::KEYS[0].doc.trim(), "A rate (Hz).");
        d.set_text("colour", " red ").unwrap();
        assert_eq!(d.colour, Colour::Red);
        assert_eq!(
            d.set_text("count", "-1"),
            Err(SetError::BadValue("a whole number ≥ 0"))
        );
        assert_eq!(d.set_text("nope", "1"), Err(SetError::UnknownKey));
        d.set_text("flag", "on").unwrap();
        assert!(d.flag);
        let mut s = heapless_like::Buf::default();
        d.write_text("colour", &mut s).unwrap().unwrap();
        assert_eq!(s.as_str(), "red");
        assert!(d.validate().is_ok());
        d.count = 11;
        assert_eq!(d.validate().unwrap_err().setting, "count");
        d.count = 3;
        d.fraction = f32::NAN;
        assert_eq!(d.validate().unwrap_err().setting, "fraction");
        let base = Demo::default();
        let mut other = base;
        other.fraction = 0.7;
        assert!(!base.restarts(&other));
        other.rate_hz = 4.0;
        assert!(base.restarts(&other));
    }

    #[test]
    fn every_value_type_round_trips_through_text() {
        for x in [0.0f32, 1e-13, -2.5, 6.328e-3, f32::INFINITY] {
            let mut s = heapless_like::Buf::default();
            x.write_text(&mut s).unwrap();
            assert_eq!(f32::parse_text(s.as_str()), Some(x));
        }
        assert_eq!(Colour::TAKES, "red | green");
        assert_eq!(Colour::ALL, &[Colour::Red, Colour::Green]);
        assert_eq!(bool::parse_text("maybe"), None);
    }

    /// A fixed-size text buffer for the tests (the crate has no allocator).
    mod heapless_like {
        pub struct Buf {
            bytes: [u8; 64],
            len: usize,
        }
        impl Default for Buf {
            fn default() -> Self {
                Buf {
                    bytes: [0; 64],
                    len: 0,
                }
            }
        }
        impl Buf {
            pub fn as_str(&self) -> &str {
                core::str::from_utf8(&self.bytes[..self.len]).unwrap()
            }
        }
        impl core::fmt::Write for Buf {
            fn write_str(&mut self, s: &str) -> core::fmt::Result {
                let b = s.as_bytes();
                if self.len + b.len() > self.bytes.len() {
                    return Err(core::fmt::Error);
                }
                self.bytes[self.len..self.len + b.len()].copy_from_slice(b);
                self.len += b.len();
                Ok(())
            }
        }
    }
}
