//! What a payload may hold when it arrives, and the check that it does: the boundary between
//! another process's shared memory and this one's Rust values.
//!
//! A sample is written by a peer this process does not control (a driver from elsewhere, a
//! Python node, a bug). Rust `enum` and `bool` fields would be undefined behaviour for any other
//! bit pattern, so none travels: every such field is a [`Code`], a `u32` converted back with a
//! check ([`Code::get`]). The remaining hazard is a count beyond its capacity (iceoryx2's
//! `StaticVec` and `StaticString` trust their length field), and text that is not UTF-8.
//! [`Validate`] checks all of it, field by field (the impls come with each payload's layout, so
//! a field cannot be left out), and names the first field that is wrong.
//!
//! Every payload type is valid for any bit pattern once its codes are `u32`: a bitwise copy out
//! of shared memory is a value of the type, which [`Validate::validate`] then checks
//! ([`crate::topics::Subscriber::receive`] does both, so what is checked is what is used).

use core::fmt;
use core::marker::PhantomData;

use iceoryx2::prelude::ZeroCopySend;
use iceoryx2_bb_container::string::{StaticString, String as _};
use iceoryx2_bb_container::vector::{StaticVec, Vector as _};

/// A field-less enum (or `bool`) that can travel as a [`Code`].
pub trait WireEnum: Copy + PartialEq + fmt::Debug + 'static {
    /// The type's name, for errors and layouts.
    const NAME: &'static str;
    /// Every value with its code, in declaration order.
    const CODES: &'static [(Self, u32, &'static str)];

    /// The code of `self`.
    #[must_use]
    fn code(self) -> u32 {
        Self::CODES
            .iter()
            .find(|(v, _, _)| *v == self)
            .map_or(u32::MAX, |&(_, c, _)| c)
    }

    /// The value of `code`, `None` for a code no sender writes.
    #[must_use]
    fn from_code(code: u32) -> Option<Self> {
        Self::CODES
            .iter()
            .find(|&&(_, c, _)| c == code)
            .map(|&(v, _, _)| v)
    }
}

impl WireEnum for bool {
    const NAME: &'static str = "bool";
    const CODES: &'static [(Self, u32, &'static str)] = &[(false, 0, "false"), (true, 1, "true")];
}

/// An enum's value as it lies in shared memory: a `u32` code. [`Code::get`] converts it back
/// and refuses a code that names no value; comparing with a value (`code == Enum::Variant`) is
/// false for such a code.
#[repr(transparent)]
pub struct Code<E: WireEnum> {
    raw: u32,
    _enum: PhantomData<E>,
}

// SAFETY: a `u32` in a `#[repr(transparent)]` wrapper: self-contained, no pointers, valid for
// every bit pattern.
unsafe impl<E: WireEnum> ZeroCopySend for Code<E> {}

impl<E: WireEnum> Code<E> {
    /// The code of `value`.
    #[must_use]
    pub fn new(value: E) -> Self {
        Self::from_raw(value.code())
    }

    /// Any code, valid or not (a test writing what a hostile peer would).
    #[must_use]
    pub const fn from_raw(raw: u32) -> Self {
        Self {
            raw,
            _enum: PhantomData,
        }
    }

    /// The code as it lies in memory.
    #[must_use]
    pub const fn raw(self) -> u32 {
        self.raw
    }

    /// The value.
    ///
    /// # Errors
    /// [`BadCode`] for a code that names no value of `E`.
    pub fn get(self) -> Result<E, BadCode> {
        E::from_code(self.raw).ok_or(BadCode {
            type_name: E::NAME,
            code: self.raw,
        })
    }
}

impl Code<bool> {
    /// Whether the code is `true`'s (an invalid code is not).
    #[must_use]
    pub const fn is_true(self) -> bool {
        self.raw == 1
    }
}

impl<E: WireEnum> From<E> for Code<E> {
    fn from(value: E) -> Self {
        Self::new(value)
    }
}

impl<E: WireEnum> Clone for Code<E> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<E: WireEnum> Copy for Code<E> {}

impl<E: WireEnum> PartialEq for Code<E> {
    fn eq(&self, other: &Self) -> bool {
        self.raw == other.raw
    }
}

impl<E: WireEnum> Eq for Code<E> {}

impl<E: WireEnum> PartialEq<E> for Code<E> {
    fn eq(&self, other: &E) -> bool {
        self.raw == other.code()
    }
}

impl<E: WireEnum + Default> Default for Code<E> {
    fn default() -> Self {
        Self::new(E::default())
    }
}

impl<E: WireEnum> fmt::Debug for Code<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.get() {
            Ok(v) => v.fmt(f),
            Err(_) => write!(f, "{}(invalid code {})", E::NAME, self.raw),
        }
    }
}

/// A [`Code`] that names no value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{code} is no {type_name} code")]
pub struct BadCode {
    /// The enum.
    pub type_name: &'static str,
    /// The code found.
    pub code: u32,
}

/// Why a payload was refused: the path of the first wrong field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    /// The field, from the payload down (`observations[3].id`); empty for the payload itself.
    pub path: String,
    /// What is wrong.
    pub why: String,
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.path.is_empty() {
            f.write_str(&self.why)
        } else {
            write!(f, "{}: {}", self.path, self.why)
        }
    }
}

impl std::error::Error for Invalid {}

impl Invalid {
    /// `why`, of the value itself.
    #[must_use]
    pub fn new(why: impl fmt::Display) -> Self {
        Self {
            path: String::new(),
            why: why.to_string(),
        }
    }

    /// The same, inside the field `field` of the enclosing value.
    #[must_use]
    pub fn within(mut self, field: &str) -> Self {
        self.path = if self.path.is_empty() {
            field.to_owned()
        } else if self.path.starts_with('[') {
            format!("{field}{}", self.path)
        } else {
            format!("{field}.{}", self.path)
        };
        self
    }
}

/// A value read from shared memory that may break its type's invariants.
pub trait Validate {
    /// True for a type every value of which passes (a number): a slice of it is not walked.
    const ALWAYS_VALID: bool = false;

    /// Checks every field: codes, counts against capacities, text.
    ///
    /// # Errors
    /// The first field that is wrong.
    fn validate(&self) -> Result<(), Invalid>;
}

macro_rules! always_valid {
    ($($t:ty),*) => {
        $(impl Validate for $t {
            const ALWAYS_VALID: bool = true;

            fn validate(&self) -> Result<(), Invalid> {
                Ok(())
            }
        })*
    };
}
always_valid!(u8, u16, u32, u64, i32, i64, f32, f64, ());

impl<E: WireEnum> Validate for Code<E> {
    fn validate(&self) -> Result<(), Invalid> {
        self.get().map(|_| ()).map_err(Invalid::new)
    }
}

impl<T: Validate, const N: usize> Validate for [T; N] {
    fn validate(&self) -> Result<(), Invalid> {
        validate_all(self)
    }
}

impl<T: Validate, const N: usize> Validate for StaticVec<T, N> {
    fn validate(&self) -> Result<(), Invalid> {
        // Before anything reads the elements: `as_slice` trusts the count.
        if self.len() > N {
            return Err(Invalid::new(format!(
                "{} elements in a vector of capacity {N}",
                self.len()
            )));
        }
        validate_all(self.as_slice())
    }
}

impl<const N: usize> Validate for StaticString<N> {
    fn validate(&self) -> Result<(), Invalid> {
        // Before anything reads the bytes: `as_bytes` trusts the length.
        if self.len() > N {
            return Err(Invalid::new(format!(
                "{} bytes in a string of capacity {N}",
                self.len()
            )));
        }
        match core::str::from_utf8(self.as_bytes()) {
            Ok(_) => Ok(()),
            Err(e) => Err(Invalid::new(format!("not UTF-8 text: {e}"))),
        }
    }
}

/// A checked copy of `payload` (a sample, request or reply in another process's shared memory):
/// the copy is made first and then checked, so the sender cannot change what was checked. The
/// one place the boundary copies.
///
/// # Errors
/// The first wrong field; the refused copy is forgotten, never dropped (a `StaticVec`'s drop
/// trusts its count).
pub fn checked_copy<P: ZeroCopySend + Validate>(payload: &P) -> Result<P, Invalid> {
    // SAFETY: `P: ZeroCopySend` is self-contained (no pointers, no drop that frees) and, with
    // every enum and bool a `Code`, valid for any bit pattern; the copy is handed out only once
    // it passed the check.
    let copy = core::mem::ManuallyDrop::new(unsafe { core::ptr::read(payload) });
    copy.validate()?;
    Ok(core::mem::ManuallyDrop::into_inner(copy))
}

/// A `P` from its bytes in memory (a recording's message, [`crate::tap`]), checked as a
/// subscriber checks a sample.
///
/// # Errors
/// The bytes are not `size_of::<P>()` long, or make a value that is refused.
pub fn checked_from_bytes<P: ZeroCopySend + Validate>(bytes: &[u8]) -> Result<P, Invalid> {
    if bytes.len() != core::mem::size_of::<P>() {
        return Err(Invalid::new(format!(
            "{} bytes, not the {} of the type",
            bytes.len(),
            core::mem::size_of::<P>()
        )));
    }
    // SAFETY: `bytes` holds a `P`'s worth; `P: ZeroCopySend` is self-contained and valid for
    // any bit pattern (every enum and bool a `Code`); the value is handed out only once it
    // passed the check, and never dropped before.
    let copy = core::mem::ManuallyDrop::new(unsafe {
        core::ptr::read_unaligned(bytes.as_ptr().cast::<P>())
    });
    copy.validate()?;
    Ok(core::mem::ManuallyDrop::into_inner(copy))
}

/// Every element of `items`, naming the first wrong one by its index.
///
/// # Errors
/// The first element that is wrong.
pub fn validate_all<T: Validate>(items: &[T]) -> Result<(), Invalid> {
    if T::ALWAYS_VALID {
        return Ok(()); // a frame's pixels: nothing to walk
    }
    for (i, item) in items.iter().enumerate() {
        item.validate().map_err(|e| e.within(&format!("[{i}]")))?;
    }
    Ok(())
}

/// Declares a field-less enum that travels as a [`Code`]: the enum (with the attributes and doc
/// comments given, and `Debug, Clone, Copy, PartialEq, Eq`), its [`WireEnum`] codes (explicit,
/// never reused) and its layout.
#[macro_export]
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $t:ident {
            $($(#[$vmeta:meta])* $v:ident = $code:literal),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        $vis enum $t {
            $($(#[$vmeta])* $v),*
        }

        impl $crate::wire::WireEnum for $t {
            const NAME: &'static str = stringify!($t);
            const CODES: &'static [(Self, u32, &'static str)] =
                &[$((Self::$v, $code, stringify!($v))),*];

            fn code(self) -> u32 {
                match self {
                    $(Self::$v => $code),*
                }
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::wire_enum! {
        /// A test enum.
        #[derive(Default)]
        enum Colour {
            /// Red.
            #[default]
            Red = 0,
            /// Blue, with a gap before it.
            Blue = 5,
        }
    }

    #[test]
    fn a_code_converts_back_only_to_a_value_of_its_enum() {
        assert_eq!(Code::new(Colour::Blue).raw(), 5);
        assert_eq!(Code::<Colour>::from_raw(5).get(), Ok(Colour::Blue));
        assert_eq!(Code::<Colour>::default(), Colour::Red);
        let bad = Code::<Colour>::from_raw(1);
        assert_eq!(
            bad.get(),
            Err(BadCode {
                type_name: "Colour",
                code: 1
            })
        );
        assert!(bad != Colour::Red && bad != Colour::Blue);
        assert_eq!(format!("{bad:?}"), "Colour(invalid code 1)");
        assert_eq!(
            Code::<bool>::from_raw(2).get().map_err(|e| e.to_string()),
            Err("2 is no bool code".into())
        );
        assert_eq!(Code::<bool>::new(true).raw(), 1);
    }

    #[test]
    fn counts_beyond_the_capacity_and_bad_text_are_named() {
        let mut v: StaticVec<Code<Colour>, 4> = StaticVec::new();
        v.push(Colour::Red.into()).expect("room");
        v.push(Code::from_raw(9)).expect("room");
        let e = v.validate().expect_err("a bad code in it");
        assert_eq!(
            e.within("colours").to_string(),
            "colours[1]: 9 is no Colour code"
        );

        // A hostile peer's count: the bytes of a vector whose length field says 5 of 4.
        let mut hostile = StaticVec::<u32, 4>::new();
        // SAFETY: a `StaticVec<u32, 4>` is `{ [u32; 4], u64 }` (`#[repr(C)]`): the count is
        // the last 8 bytes; any u64 there is a value of the type (only its methods trust it).
        unsafe {
            let base = core::ptr::from_mut(&mut hostile).cast::<u8>();
            base.add(size_of::<StaticVec<u32, 4>>() - 8)
                .cast::<u64>()
                .write_unaligned(5);
        }
        assert_eq!(
            hostile.validate().map_err(|e| e.to_string()),
            Err("5 elements in a vector of capacity 4".into())
        );
        core::mem::forget(hostile); // its drop would trust the count
    }
}

/// Arbitrary bytes as every payload of every registered topic: the check never panics, and a
/// payload it passes can be read whole (its slices and texts) without going out of bounds.
#[cfg(test)]
mod properties {
    use core::fmt::Debug;

    use iceoryx2::prelude::ZeroCopySend;
    use proptest::prelude::*;

    use super::Validate;
    use crate::topics::{RequestTopic, SliceHeader, Topic};

    /// Cases per payload type and run.
    const CASES: u32 = 1000;

    /// A value of `P` made of `bytes` (exactly its size).
    fn from_bytes<P>(bytes: &[u8]) -> core::mem::ManuallyDrop<P> {
        assert_eq!(bytes.len(), size_of::<P>());
        // SAFETY: every payload is valid for any bit pattern (codes are u32; a count beyond its
        // capacity is what `validate` refuses, and the value is never dropped).
        core::mem::ManuallyDrop::new(unsafe {
            core::ptr::read_unaligned(bytes.as_ptr().cast::<P>())
        })
    }

    /// The check of `P` made of `bytes`: it returns (no panic); a payload it passes was read
    /// whole by the check itself (every slice and text within its count), in bounds.
    fn check_bytes<P: Validate + Debug>(bytes: &[u8]) -> Result<(), TestCaseError> {
        let value = from_bytes::<P>(bytes);
        let _ = value.validate();
        Ok(())
    }

    /// The same bytes with every 8-byte word that could be a count set to a small number,
    /// around the capacities (32, 64, 8 ...), for one word in three: random counts are almost
    /// never below a capacity, so this reaches the element checks.
    fn words_near_capacities(mut bytes: Vec<u8>, pick: &[u8]) -> Vec<u8> {
        for (i, chunk) in bytes.chunks_exact_mut(8).enumerate() {
            let k = pick.get(i).copied().unwrap_or(0);
            if k % 3 == 0 {
                chunk.copy_from_slice(&u64::from(k % 70).to_ne_bytes());
            }
        }
        bytes
    }

    fn run<P: Validate + Debug>() {
        let n = size_of::<P>();
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(CASES));
        runner
            .run(
                &(
                    proptest::collection::vec(any::<u8>(), n),
                    proptest::collection::vec(any::<u8>(), n / 8 + 1),
                ),
                |(bytes, pick)| {
                    check_bytes::<P>(&bytes)?;
                    check_bytes::<P>(&words_near_capacities(bytes, &pick))
                },
            )
            .unwrap_or_else(|e| panic!("{}: {e}", core::any::type_name::<P>()));
    }

    fn value<P: Validate + Debug + ZeroCopySend>(_: &Topic<P>) -> &'static str {
        run::<P>();
        core::any::type_name::<P>()
    }

    fn slice<T: Validate + Debug + ZeroCopySend, H: SliceHeader<T> + Debug + ZeroCopySend>(
        _: &Topic<[T], H>,
    ) -> &'static str {
        run::<H>();
        run::<T>();
        core::any::type_name::<H>()
    }

    fn request<Req: Validate + Debug + ZeroCopySend, Resp: Validate + Debug + ZeroCopySend>(
        _: &RequestTopic<Req, Resp>,
    ) -> &'static str {
        run::<Req>();
        run::<Resp>();
        core::any::type_name::<Req>()
    }

    macro_rules! every_topic {
        ($( $kind:ident $name:ident ),*) => {
            vec![$( $kind(&crate::topics::$name) ),*]
        };
    }

    #[test]
    fn arbitrary_bytes_never_break_a_payload_check() {
        let checked: Vec<&str> = crate::topics::with_declared!(every_topic);
        // Every registered topic, so a new one is covered without a line here.
        assert_eq!(checked.len(), crate::registry::registry().len());
    }
}
