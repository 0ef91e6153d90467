//! The names users type for the option enums: enhancement methods, image and depth formats,
//! refinements, output sizes, alignments.
//!
//! Each enum derives its names in one place, the `strum` attributes on its definition:
//! parsing (`FromStr`, via `EnumString`), printing (`Display` and `name()`, via
//! `IntoStaticStr`), the list of accepted names (`VariantNames`) and of variants
//! (`VariantArray`). `serde` and `utoipa` read the same `rename_all` spelling. The "unknown …"
//! error of each enum is built from that list by the helpers here, so a message always names
//! exactly the values the parser accepts.

use strum::VariantNames;

/// `a, b, c` — every accepted name of `T`, in declaration order.
pub fn comma_list<T: VariantNames>() -> String {
    T::VARIANTS.join(", ")
}

/// `a or b`, `a, b or c` — every accepted name of `T`, for prose.
pub fn or_list<T: VariantNames>() -> String {
    match T::VARIANTS {
        [] => String::new(),
        [one] => (*one).to_owned(),
        [rest @ .., last] => format!("{} or {last}", rest.join(", ")),
    }
}

#[cfg(test)]
mod tests {
    //! The error texts users see (HTTP 400 `detail`, CLI messages), exactly as they read
    //! before the names were derived.
    use crate::codec::{DepthFormat, ImageFormat};
    use crate::enhance::Method;
    use crate::eval::Align;
    use crate::pipeline::{OutputSize, Refine};

    fn err<T: std::str::FromStr>(s: &str) -> String
    where
        T::Err: std::fmt::Display,
    {
        match s.parse::<T>() {
            Ok(_) => panic!("{s:?} parsed"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn unknown_names_keep_their_messages() {
        assert_eq!(
            err::<Refine>("sharp"),
            "unknown refine 'sharp' (expected guided, none or mask)"
        );
        assert_eq!(
            err::<OutputSize>("huge"),
            "unknown size 'huge' (expected input or model)"
        );
        assert_eq!(
            err::<Align>("sideways"),
            "unknown align 'sideways' (expected one of none, median, scale-shift, auto)"
        );
        assert_eq!(
            err::<ImageFormat>("gif"),
            "unknown image format \"gif\": expected one of png, jpeg"
        );
        assert_eq!(
            err::<DepthFormat>("tiff"),
            "unknown depth format \"tiff\": expected one of png16, exr, npy, colormap"
        );
        let method = err::<Method>("sepia");
        assert!(
            method.starts_with(
                "unknown enhancement method 'sepia' (expected one of none, compensate, whitebalance, ghe, unsharp, fusion"
            ),
            "{method}"
        );
    }

    #[test]
    fn names_round_trip_and_keep_their_aliases() {
        for &m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
            assert_eq!(m.to_string(), m.name());
        }
        for &f in DepthFormat::ALL {
            assert_eq!(f.name().to_uppercase().parse::<DepthFormat>().unwrap(), f);
        }
        assert_eq!("JPG".parse::<ImageFormat>().unwrap(), ImageFormat::Jpeg);
        assert_eq!(ImageFormat::Jpeg.name(), "jpeg");
        assert_eq!(Align::ScaleShift.to_string(), "scale-shift");
        assert_eq!("model".parse::<OutputSize>().unwrap(), OutputSize::Model);
        assert_eq!(Refine::None.name(), "none");
        // Names are matched exactly where they were before (methods, align: case-sensitive).
        assert!("Fusion".parse::<Method>().is_err());
        assert!("AUTO".parse::<Align>().is_err());
    }

    #[test]
    fn lists_read_as_prose() {
        assert_eq!(super::or_list::<Refine>(), "guided, none or mask");
        assert_eq!(
            super::comma_list::<Align>(),
            "none, median, scale-shift, auto"
        );
    }
}
