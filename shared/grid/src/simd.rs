//! Runtime CPU dispatch for the hot loops: the same Rust body compiled twice, once for the
//! baseline x86-64 (SSE2, 4 lanes) and once with AVX2 + FMA (8 lanes, fused multiply-add),
//! the latter chosen when the CPU has both. Portable builds, no `target-cpu=native`. Bodies
//! that multiply-add write `M::madd(a, b, c)`: `a·b + c` on the baseline, one fused
//! operation (rounded once, so within an ulp of the other) on AVX2 + FMA.

// Runtime-dispatched AVX2/FMA kernels.
#![allow(unsafe_code)]

/// `a · b + c`, fused or not depending on the compiled variant.
pub(crate) trait Madd {
    fn madd(a: f32, b: f32, c: f32) -> f32;
}

/// Separate multiply and add (every x86-64).
pub(crate) struct Separate;

impl Madd for Separate {
    #[inline(always)]
    fn madd(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
}

/// One fused multiply-add (only used where the CPU has FMA: elsewhere it is a libm call).
#[cfg(target_arch = "x86_64")]
pub(crate) struct Fused;

#[cfg(target_arch = "x86_64")]
impl Madd for Fused {
    #[inline(always)]
    fn madd(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
}

/// Defines `fn $name(..)` that runs `$body` with AVX2 + FMA enabled where the CPU has them;
/// inside `$body`, `M: Madd` is the multiply-add of the variant.
macro_rules! simd_fn {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::extra_unused_type_parameters)]
            fn inner<M: $crate::simd::Madd>($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                    inner::<$crate::simd::Fused>($($arg),*)
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the running CPU supports AVX2 and FMA.
                    return unsafe { avx2($($arg),*) };
                }
            }
            inner::<$crate::simd::Separate>($($arg),*)
        }
    };
}

pub(crate) use simd_fn;
