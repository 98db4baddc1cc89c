//! The field layout of every payload: names, types, byte offsets, sizes and units, from the
//! compiler (`size_of`, `align_of`, `offset_of!`), never from source text. Recorder schemas and
//! the types of other languages are generated from it (`breadcrumb topics --layouts`).
//!
//! A struct's layout is declared by `struct_layout!` with the list of its fields; the macro also
//! emits a destructuring of the struct without `..`, so a field added to the struct but not to its
//! layout is a compile error. An enum's layout lists its variants under an exhaustive `match`,
//! for the same reason. Units come from the field's name, by the conventions of the crate root
//! (`_m`, `_m2`, `_rad`, `_ns`, `_px`, ...; [`unit_of`]).

use serde::Serialize;

/// The layout of a type as it lies in shared memory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TypeLayout {
    /// Bytes.
    pub size: usize,
    /// Alignment, bytes.
    pub align: usize,
    /// What it is.
    #[serde(flatten)]
    pub shape: Shape,
}

/// What a type is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Shape {
    /// A number: `u8`, `u16`, `u32`, `u64`, `i32`, `i64`, `f32`, `f64` (a bool travels as a
    /// [`crate::wire::Code`]).
    Scalar {
        /// Rust's (and numpy's) name of it.
        name: &'static str,
    },
    /// A field-less enum (or a bool) as a [`crate::wire::Code`]: a `u32` holding a variant's
    /// value; any other value is refused by the receiver.
    Enum {
        /// The enum's name.
        name: &'static str,
        /// Its variants and their values.
        variants: Vec<Variant>,
    },
    /// `[T; len]`.
    Array {
        /// The element.
        element: Box<TypeLayout>,
        /// Elements.
        len: usize,
    },
    /// iceoryx2's `StaticVec<T, capacity>` (`#[repr(C)]`): `capacity` elements from offset 0,
    /// then the count in use, a `u64` at `len_offset`.
    Vec {
        /// The element.
        element: Box<TypeLayout>,
        /// Elements it can hold.
        capacity: usize,
        /// Offset of the `u64` count.
        len_offset: usize,
    },
    /// iceoryx2's `StaticString<capacity>` (`#[repr(C)]`): ASCII bytes from offset 0, a NUL,
    /// then the length, a `u64` at `len_offset`.
    String {
        /// Bytes it can hold.
        capacity: usize,
        /// Offset of the `u64` length.
        len_offset: usize,
    },
    /// A `#[repr(C)]` struct.
    Struct {
        /// The struct's name.
        name: &'static str,
        /// Its type name on the wire (`breadcrumb.<Type>.v<N>`).
        type_name: &'static str,
        /// Its fields, in declaration (and offset) order.
        fields: Vec<Field>,
    },
}

/// One variant of an enum.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Variant {
    /// Its name.
    pub name: &'static str,
    /// Its value.
    pub value: i64,
}

/// One field of a struct.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Field {
    /// Its name.
    pub name: &'static str,
    /// Byte offset from the start of the struct.
    pub offset: usize,
    /// Its unit, from its name ([`unit_of`]); `None` for counts, ids, codes and flags.
    pub unit: Option<&'static str>,
    /// Its type.
    #[serde(rename = "type")]
    pub layout: TypeLayout,
}

/// A type whose layout is known.
pub trait Layout {
    /// Its layout.
    fn layout() -> TypeLayout;
}

/// The unit a field's name gives it by the crate's conventions: the suffix (`_m2` square metres,
/// `_m_s` metres per second, `_m` metres, `_rad` radians, `_ns` / `_ms` nanoseconds /
/// milliseconds, `_px` pixels, `_bytes` bytes), or a name that is a unit-less quantity
/// (certainties, unit quaternions: `"1"`), or `None`.
#[must_use]
pub fn unit_of(field: &str) -> Option<&'static str> {
    const SUFFIXES: [(&str, &str); 8] = [
        ("_m2", "m^2"),
        ("_m_s", "m/s"),
        ("_m", "m"),
        ("_rad", "rad"),
        ("_ns", "ns"),
        ("_ms", "ms"),
        ("_px", "px"),
        ("_bytes", "bytes"),
    ];
    const DIMENSIONLESS: [&str; 6] = [
        "certainty",
        "required_certainty",
        "decision_margin",
        "orientation",
        "orientation_camera",
        "world_from_vehicle",
    ];
    if DIMENSIONLESS.contains(&field) {
        return Some("1");
    }
    if field == "width" || field == "height" {
        return Some("px");
    }
    SUFFIXES
        .iter()
        .find(|(suffix, _)| field.ends_with(suffix))
        .map(|&(_, unit)| unit)
}

fn of<T>(shape: Shape) -> TypeLayout {
    TypeLayout {
        size: size_of::<T>(),
        align: align_of::<T>(),
        shape,
    }
}

macro_rules! scalars {
    ($($t:ty),*) => {
        $(impl Layout for $t {
            fn layout() -> TypeLayout {
                of::<$t>(Shape::Scalar { name: stringify!($t) })
            }
        })*
    };
}
scalars!(u8, u16, u32, u64, i32, i64, f32, f64);

impl<T: Layout, const N: usize> Layout for [T; N] {
    fn layout() -> TypeLayout {
        of::<Self>(Shape::Array {
            element: Box::new(T::layout()),
            len: N,
        })
    }
}

impl<T: Layout, const N: usize> Layout for iceoryx2_bb_container::vector::StaticVec<T, N> {
    fn layout() -> TypeLayout {
        // `#[repr(C)] { data: [MaybeUninit<T>; N], len: u64 }`: the count is the last field and
        // no element is aligned beyond 8 here, so it ends the struct.
        of::<Self>(Shape::Vec {
            element: Box::new(T::layout()),
            capacity: N,
            len_offset: size_of::<Self>() - size_of::<u64>(),
        })
    }
}

impl<const N: usize> Layout for iceoryx2_bb_container::string::StaticString<N> {
    fn layout() -> TypeLayout {
        // `#[repr(C)] { data: [MaybeUninit<u8>; N], terminator: u8, len: u64 }`.
        of::<Self>(Shape::String {
            capacity: N,
            len_offset: size_of::<Self>() - size_of::<u64>(),
        })
    }
}

#[doc(hidden)]
pub fn field<S, F: Layout>(name: &'static str, offset: usize, _get: fn(&S) -> &F) -> Field {
    Field {
        name,
        offset,
        unit: unit_of(name),
        layout: F::layout(),
    }
}

#[doc(hidden)]
pub fn struct_of<S: iceoryx2::prelude::ZeroCopySend>(
    name: &'static str,
    fields: Vec<Field>,
) -> TypeLayout {
    // SAFETY: `type_name` only returns the derive's string literal.
    let type_name = unsafe { <S as iceoryx2::prelude::ZeroCopySend>::type_name() };
    of::<S>(Shape::Struct {
        name,
        type_name,
        fields,
    })
}

impl<E: crate::wire::WireEnum> Layout for crate::wire::Code<E> {
    fn layout() -> TypeLayout {
        let variants = E::CODES
            .iter()
            .map(|&(_, value, name)| Variant {
                name,
                value: i64::from(value),
            })
            .collect();
        of::<Self>(Shape::Enum {
            name: E::NAME,
            variants,
        })
    }
}

/// Declares the [`Layout`] and the [`crate::wire::Validate`] of a `#[repr(C)]` struct from the
/// list of its fields (all of them: a missing one does not compile).
macro_rules! struct_layout {
    ($t:ident { $($f:ident),* $(,)? }) => {
        impl $crate::wire::Validate for $t {
            fn validate(&self) -> Result<(), $crate::wire::Invalid> {
                $(self.$f.validate().map_err(|e| e.within(stringify!($f)))?;)*
                Ok(())
            }
        }
        impl $crate::layout::Layout for $t {
            fn layout() -> $crate::layout::TypeLayout {
                // Every field listed: this destructuring has no `..`.
                #[allow(dead_code)]
                fn every_field_is_listed(v: &$t) {
                    let $t { $($f: _),* } = v;
                }
                $crate::layout::struct_of::<$t>(
                    stringify!($t),
                    vec![$($crate::layout::field(
                        stringify!($f),
                        core::mem::offset_of!($t, $f),
                        |v: &$t| &v.$f,
                    )),*],
                )
            }
        }
    };
}

// ---------------------------------------------------------------------------------------------
// The layouts of the messages (every `#[repr(C)]` type of `messages`).

use crate::messages::*;

struct_layout!(FrameHeader {
    seq,
    stamp_ns,
    width,
    height,
    stride_bytes,
    pixel_format
});
struct_layout!(MarkerObservation {
    id,
    decision_margin,
    corners_px,
    position_camera_m,
    orientation_camera
});
struct_layout!(StageSpan {
    received_ns,
    done_ns
});
struct_layout!(LoopTrace {
    detector,
    noise,
    fusion
});
struct_layout!(MarkerObservations {
    frame_seq,
    source_stamp_ns,
    trace,
    observations
});
struct_layout!(PredictedCovariance {
    id,
    usability,
    lambda_max_m2,
    covariance_camera_m2,
    certainty
});
struct_layout!(ObservationCovariances {
    frame_seq,
    source_stamp_ns,
    trace,
    entries
});
struct_layout!(PoseEstimate {
    frame_seq,
    source_stamp_ns,
    trace,
    status,
    position_world_m,
    covariance_world_m2,
    certainty,
    marker_ids
});
struct_layout!(MarkerPose {
    x_m,
    y_m,
    z_m,
    yaw_rad
});
struct_layout!(MarkerMapEntry {
    id,
    in_gripper,
    pose
});
struct_layout!(MarkerMap {
    epoch,
    version,
    stamp_ns,
    markers
});
struct_layout!(MarkerRequest {
    request_id,
    operation,
    marker_id,
    pose
});
struct_layout!(MarkerReply {
    request_id,
    status,
    map_version
});
struct_layout!(VehicleAttitude {
    stamp_ns,
    world_from_vehicle
});
struct_layout!(WorldPose {
    position_m,
    orientation
});
struct_layout!(SimWorld {
    stamp_ns,
    version,
    vehicle,
    cell_size_m,
    marker_side_m,
    markers,
    blocks
});
struct_layout!(FrameTruth {
    frame_seq,
    source_stamp_ns,
    camera,
    vehicle,
    world_version
});
struct_layout!(VehicleStatus {
    stamp_ns,
    link,
    armed,
    guided,
    pilot_override,
    mode,
    heartbeat_age_ms,
    sent,
    received,
    lost,
    depth_m,
    reason
});
struct_layout!(VehicleSetpoint {
    stamp_ns,
    position_m,
    yaw_rad,
    max_speed_m_s
});
struct_layout!(ManipulatorCommand {
    command_id,
    operation,
    marker_id,
    slot
});
struct_layout!(ManipulatorReply { command_id, status });
struct_layout!(PlanAction {
    index,
    kind,
    marker_id,
    from,
    to
});
struct_layout!(PlanHeader {
    plan_id,
    stamp_ns,
    cell_size_m,
    coverage_radius_m,
    action_count
});
struct_layout!(MissionStatus {
    stamp_ns,
    plan_id,
    state,
    next_action,
    actions_total,
    blocks_placed,
    markers_moved,
    certainty,
    required_certainty,
    reason,
    acknowledged
});
struct_layout!(MissionControl {
    command_id,
    stamp_ns,
    command
});
struct_layout!(PlanRequest {
    request_id,
    cell_size_m,
    coverage_radius_m,
    seed,
    refine,
    blocks,
    markers
});
struct_layout!(PlanReply {
    request_id,
    status,
    plan_id,
    action_count,
    reason
});
struct_layout!(InputHealth {
    topic,
    received,
    dropped,
    invalid,
    last_invalid,
    last_ns
});
struct_layout!(JournalHeader {
    stamp_ns,
    sequence,
    request_sequence,
    service,
    topic,
    type_name,
    kind,
    payload_len
});
struct_layout!(NodeHealth {
    stamp_ns,
    service,
    pid,
    state,
    sequence,
    wakeups,
    published,
    warnings,
    reason,
    inputs
});

/// The bytes of `value` as they lie in memory, into `out` (cleared first, then `size_of::<P>()`
/// long): every byte that holds a field's value as it is, every other byte zero (padding, and
/// the places of a vector or string past its count, which may never have been written). What a
/// recorder stores: the value bit for bit, nothing uninitialized, so a reader with the layout
/// decodes it and a replay publishes it unchanged.
pub fn defined_bytes<P: Layout>(value: &P, out: &mut Vec<u8>) {
    let layout = P::layout();
    out.clear();
    out.resize(layout.size, 0);
    // SAFETY: `value` is a live `P` of `layout.size` bytes, the layout the compiler's.
    unsafe { copy_defined(&layout, (&raw const *value).cast::<u8>(), out) };
}

/// The elements of `items` as [`defined_bytes`] lays them out, one after the other, appended
/// to `out`.
pub fn extend_defined<T: Layout>(items: &[T], out: &mut Vec<u8>) {
    let layout = T::layout();
    if let Shape::Scalar { .. } = layout.shape {
        // A number has no padding: the elements' bytes as they are (a frame's pixels).
        // SAFETY: a slice of scalars is `size_of_val` initialized bytes.
        out.extend_from_slice(unsafe {
            core::slice::from_raw_parts(items.as_ptr().cast::<u8>(), size_of_val(items))
        });
        return;
    }
    for item in items {
        let at = out.len();
        out.resize(at + layout.size, 0);
        // SAFETY: as in `defined_bytes`, for each element.
        unsafe { copy_defined(&layout, (&raw const *item).cast::<u8>(), &mut out[at..]) };
    }
}

/// Copies the defined bytes of a value of `layout` at `src` into `dst` (zeroed by the caller).
///
/// # Safety
/// `src` points to `layout.size` readable bytes of a value of that layout; `dst` is at least
/// that long. A vector's or string's count is clamped to its capacity.
unsafe fn copy_defined(layout: &TypeLayout, src: *const u8, dst: &mut [u8]) {
    // SAFETY (every read): offsets and sizes from the compiler's layout of the value at `src`.
    unsafe {
        match &layout.shape {
            Shape::Scalar { .. } | Shape::Enum { .. } => {
                core::ptr::copy_nonoverlapping(src, dst.as_mut_ptr(), layout.size);
            }
            Shape::Array { element, len } => {
                for i in 0..*len {
                    let at = i * element.size;
                    copy_defined(element, src.add(at), &mut dst[at..]);
                }
            }
            Shape::Vec {
                element,
                capacity,
                len_offset,
            } => {
                let len = src.add(*len_offset).cast::<u64>().read_unaligned();
                let len = usize::try_from(len).unwrap_or(usize::MAX).min(*capacity);
                for i in 0..len {
                    let at = i * element.size;
                    copy_defined(element, src.add(at), &mut dst[at..]);
                }
                core::ptr::copy_nonoverlapping(
                    src.add(*len_offset),
                    dst.as_mut_ptr().add(*len_offset),
                    size_of::<u64>(),
                );
            }
            Shape::String {
                capacity,
                len_offset,
            } => {
                let len = src.add(*len_offset).cast::<u64>().read_unaligned();
                let len = usize::try_from(len).unwrap_or(usize::MAX).min(*capacity);
                core::ptr::copy_nonoverlapping(src, dst.as_mut_ptr(), len);
                core::ptr::copy_nonoverlapping(
                    src.add(*len_offset),
                    dst.as_mut_ptr().add(*len_offset),
                    size_of::<u64>(),
                );
            }
            Shape::Struct { fields, .. } => {
                for f in fields {
                    copy_defined(&f.layout, src.add(f.offset), &mut dst[f.offset..]);
                }
            }
        }
    }
}

/// The top-level `u64` field `name` of a struct of `layout`, read from its bytes `bytes` (as
/// [`defined_bytes`] gives them); `None` if there is no such field or too few bytes.
#[must_use]
pub fn read_u64_field(layout: &TypeLayout, name: &str, bytes: &[u8]) -> Option<u64> {
    let Shape::Struct { fields, .. } = &layout.shape else {
        return None;
    };
    let f = fields
        .iter()
        .find(|f| f.name == name && f.layout.shape == Shape::Scalar { name: "u64" })?;
    let raw = bytes.get(f.offset..f.offset + 8)?;
    Some(u64::from_le_bytes(raw.try_into().ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field of every struct reached from `t`, with its absolute offset.
    fn walk(t: &TypeLayout, base: usize, out: &mut Vec<(String, usize, TypeLayout)>) {
        if let Shape::Struct { fields, .. } = &t.shape {
            for f in fields {
                out.push((f.name.to_owned(), base + f.offset, f.layout.clone()));
                walk(&f.layout, base + f.offset, out);
            }
        }
    }

    #[test]
    fn fields_lie_in_order_inside_their_struct_without_overlap() {
        for (name, layout) in crate::registry::layouts() {
            let Shape::Struct { fields, .. } = &layout.shape else {
                panic!("{name} is no struct");
            };
            let mut end = 0;
            for f in fields {
                assert!(
                    f.offset >= end,
                    "{name}.{} overlaps the field before",
                    f.name
                );
                assert_eq!(f.offset % f.layout.align, 0, "{name}.{} misaligned", f.name);
                end = f.offset + f.layout.size;
            }
            assert!(
                end <= layout.size,
                "{name}: fields end at {end} of {}",
                layout.size
            );
            let mut nested = Vec::new();
            walk(&layout, 0, &mut nested);
            assert!(nested.iter().all(|(_, at, l)| at + l.size <= layout.size));
        }
    }

    #[test]
    fn known_offsets_match_the_compiler() {
        let Shape::Struct {
            fields, type_name, ..
        } = PoseEstimate::layout().shape
        else {
            panic!("a struct");
        };
        assert_eq!(type_name, "breadcrumb.PoseEstimate.v2");
        let position = fields
            .iter()
            .find(|f| f.name == "position_world_m")
            .unwrap();
        assert_eq!(
            position.offset,
            core::mem::offset_of!(PoseEstimate, position_world_m)
        );
        assert_eq!(position.unit, Some("m"));
        assert_eq!(position.layout.size, 24);
        let Shape::Vec {
            capacity,
            len_offset,
            ..
        } = &fields
            .iter()
            .find(|f| f.name == "marker_ids")
            .unwrap()
            .layout
            .shape
        else {
            panic!("marker_ids is a StaticVec");
        };
        assert_eq!(*capacity, MAX_OBSERVATIONS);
        // The count right after the ids (32 u32 = 128 bytes, 8-aligned).
        assert_eq!(*len_offset, MAX_OBSERVATIONS * 4);
        let status = MissionStatus::layout();
        let Shape::Struct { fields, .. } = &status.shape else {
            panic!()
        };
        let reason = fields.iter().find(|f| f.name == "reason").unwrap();
        assert_eq!(
            reason.layout.shape,
            Shape::String {
                capacity: REASON_CAPACITY,
                len_offset: (REASON_CAPACITY + 1).next_multiple_of(8)
            }
        );
    }

    #[test]
    fn a_static_vec_and_string_hold_their_count_where_the_layout_says() {
        use iceoryx2_bb_container::string::StaticString;
        use iceoryx2_bb_container::vector::{StaticVec, Vector as _};
        let mut v = StaticVec::<u32, 5>::new();
        v.push(7).unwrap();
        v.push(9).unwrap();
        let Shape::Vec { len_offset, .. } = StaticVec::<u32, 5>::layout().shape else {
            panic!()
        };
        // SAFETY: reads plain bytes of a `#[repr(C)]` value at offsets inside it.
        let (first, len) = unsafe {
            let p = (&raw const v).cast::<u8>();
            (
                p.cast::<u32>().read_unaligned(),
                p.add(len_offset).cast::<u64>().read_unaligned(),
            )
        };
        assert_eq!((first, len), (7, 2));
        let s = StaticString::<10>::try_from("abc").unwrap();
        let Shape::String { len_offset, .. } = StaticString::<10>::layout().shape else {
            panic!()
        };
        // SAFETY: as above.
        let (bytes, len) = unsafe {
            let p = (&raw const s).cast::<u8>();
            (
                [p.read(), p.add(1).read(), p.add(2).read()],
                p.add(len_offset).cast::<u64>().read_unaligned(),
            )
        };
        assert_eq!((&bytes, len), (b"abc", 3));
    }

    #[test]
    fn every_float_has_a_unit() {
        for (name, layout) in crate::registry::layouts() {
            let mut fields = Vec::new();
            walk(&layout, 0, &mut fields);
            for (field, _, l) in fields {
                let mut leaf = &l;
                while let Shape::Array { element, .. } | Shape::Vec { element, .. } = &leaf.shape {
                    leaf = element;
                }
                if matches!(
                    leaf.shape,
                    Shape::Scalar {
                        name: "f64" | "f32"
                    }
                ) {
                    assert!(
                        unit_of(&field).is_some(),
                        "{name}.{field}: a float without a unit"
                    );
                }
            }
        }
    }

    #[test]
    fn defined_bytes_are_the_fields_bit_for_bit_and_zero_elsewhere() {
        use crate::{MarkerObservation, MarkerObservations};
        use iceoryx2_bb_container::vector::Vector as _;
        let mut obs = MarkerObservations {
            frame_seq: 42,
            ..MarkerObservations::default()
        };
        obs.observations
            .push(MarkerObservation {
                id: 7,
                ..MarkerObservation::default()
            })
            .unwrap();
        let mut bytes = Vec::new();
        defined_bytes(&obs, &mut bytes);
        assert_eq!(bytes.len(), size_of::<MarkerObservations>());
        let layout = MarkerObservations::layout();
        assert_eq!(read_u64_field(&layout, "frame_seq", &bytes), Some(42));
        assert_eq!(read_u64_field(&layout, "no_such_field", &bytes), None);
        // The same bytes read back are the same value.
        // SAFETY: `bytes` holds a `MarkerObservations` laid out by the compiler, every field
        // valid for its bits.
        let back: MarkerObservations = unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast()) };
        assert_eq!(back, obs);
        // Everything past the one element's place and before the count is zero.
        let Shape::Struct { fields, .. } = &layout.shape else {
            panic!()
        };
        let field = fields.iter().find(|f| f.name == "observations").unwrap();
        let Shape::Vec {
            element,
            len_offset,
            ..
        } = &field.layout.shape
        else {
            panic!()
        };
        let unused = field.offset + element.size..field.offset + len_offset;
        assert!(bytes[unused].iter().all(|&b| b == 0));
        let mut appended = vec![1, 2];
        extend_defined(&[obs.clone(), obs.clone()], &mut appended);
        assert_eq!(&appended[2..2 + bytes.len()], &bytes[..]);
        assert_eq!(appended.len(), 2 + 2 * bytes.len());
        let mut pixels = Vec::new();
        extend_defined(&[3_u8, 4, 5], &mut pixels);
        assert_eq!(pixels, [3, 4, 5]);
    }
}
