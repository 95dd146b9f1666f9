//! Anatomical view presets of the camera (`fv-render --view`, and the suggestion `fv-prep` prints).
//! Consumes a preset name (or a file's patient frame); produces a view direction and up vector in
//! the volume's index/object space, as [`crate::view::ViewSpec`] takes them.
//!
//! Orientation: the `.fvs` file does not record the patient frame, so the presets are defined
//! under the common LPS-like convention (x → patient left, y → posterior, z → superior).
//! [`preset_for_axes`] maps a preset into index space for a known frame (fv-prep prints that
//! suggestion when the file's frame is not the identity).

/// Named anatomical views, in LPS: the camera sits on the named side of the patient and looks
/// across the volume toward the opposite side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewPreset {
    Anterior,
    Posterior,
    Left,
    Right,
    Superior,
    Inferior,
}

pub const PRESET_NAMES: &str = "anterior, posterior, left, right, superior, inferior";

impl ViewPreset {
    pub const ALL: [ViewPreset; 6] = [
        ViewPreset::Anterior,
        ViewPreset::Posterior,
        ViewPreset::Left,
        ViewPreset::Right,
        ViewPreset::Superior,
        ViewPreset::Inferior,
    ];
}

/// `--view NAME` (case-insensitive; front, back, top and bottom are aliases).
impl clap::ValueEnum for ViewPreset {
    fn value_variants<'a>() -> &'a [Self] {
        &ViewPreset::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        let alias = match self {
            ViewPreset::Anterior => Some("front"),
            ViewPreset::Posterior => Some("back"),
            ViewPreset::Superior => Some("top"),
            ViewPreset::Inferior => Some("bottom"),
            _ => None,
        };
        Some(clap::builder::PossibleValue::new(self.name()).aliases(alias))
    }
}

/// `"view": "NAME"` in a `--views` file, read as `--view` reads it.
impl<'de> serde::Deserialize<'de> for ViewPreset {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        ViewPreset::from_name(&s)
            .ok_or_else(|| serde::de::Error::custom(format!("view {s:?}: expected one of {PRESET_NAMES}")))
    }
}

impl ViewPreset {
    pub fn from_name(s: &str) -> Option<ViewPreset> {
        use ViewPreset::*;
        Some(match s.trim().to_ascii_lowercase().as_str() {
            "anterior" | "front" => Anterior,
            "posterior" | "back" => Posterior,
            "left" => Left,
            "right" => Right,
            "superior" | "top" => Superior,
            "inferior" | "bottom" => Inferior,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            ViewPreset::Anterior => "anterior",
            ViewPreset::Posterior => "posterior",
            ViewPreset::Left => "left",
            ViewPreset::Right => "right",
            ViewPreset::Superior => "superior",
            ViewPreset::Inferior => "inferior",
        }
    }

    /// (view direction, up) in LPS. Side views keep superior up; the axial views put anterior up
    /// (the radiological habit), so every preset is a non-mirrored picture of the patient.
    pub fn dir_up_lps(self) -> ([f64; 3], [f64; 3]) {
        match self {
            // Camera in front of the face (−y) looking toward +y (posterior).
            ViewPreset::Anterior => ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
            ViewPreset::Posterior => ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
            // Camera on the patient's left (+x) looking toward −x.
            ViewPreset::Left => ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            ViewPreset::Right => ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            // Camera above the head looking down (−z), anterior (−y) up.
            ViewPreset::Superior => ([0.0, 0.0, -1.0], [0.0, -1.0, 0.0]),
            ViewPreset::Inferior => ([0.0, 0.0, 1.0], [0.0, -1.0, 0.0]),
        }
    }
}

/// The preset's (direction, up) in index space for a volume whose index axes point along
/// `axes[a]` (unit LPS vectors, as `volume::Orientation::axes`): the components of the
/// LPS vectors on the index axes (the axes are orthonormal for every reader).
pub fn preset_for_axes(p: ViewPreset, axes: &[[f64; 3]; 3]) -> ([f64; 3], [f64; 3]) {
    let (d, u) = p.dir_up_lps();
    let to_index = |v: [f64; 3]| -> [f64; 3] {
        std::array::from_fn(|a| {
            let c = axes[a][0] * v[0] + axes[a][1] * v[1] + axes[a][2] * v[2];
            // Tidy round-off so suggestions print as 0, ±1.
            if c.abs() < 1e-12 {
                0.0
            } else {
                c
            }
        })
    };
    (to_index(d), to_index(u))
}

/// True when `axes` is the identity (within 1e-6): the presets are then exact.
pub fn is_identity(axes: &[[f64; 3]; 3]) -> bool {
    (0..3).all(|a| (0..3).all(|b| (axes[a][b] - if a == b { 1.0 } else { 0.0 }).abs() < 1e-6))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    }

    fn norm(v: [f64; 3]) -> f64 {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }

    #[test]
    fn presets_are_unmirrored_views_of_the_patient() {
        // right = d × up must be the patient's left for anterior (viewer faces the patient), and
        // every preset's up is perpendicular to its direction.
        let (d, u) = ViewPreset::Anterior.dir_up_lps();
        assert_eq!(cross(d, u), [1.0, 0.0, 0.0]);
        let (d, u) = ViewPreset::Posterior.dir_up_lps();
        assert_eq!(cross(d, u), [-1.0, 0.0, 0.0]);
        let (d, u) = ViewPreset::Left.dir_up_lps();
        // Seen from the patient's left the face is on the image's left, the back of the head right.
        assert_eq!(cross(d, u), [0.0, 1.0, 0.0]);
        let (d, u) = ViewPreset::Superior.dir_up_lps();
        // Seen from above with the nose up, the patient's right is on the image's right.
        assert_eq!(cross(d, u), [-1.0, 0.0, 0.0]);
        for name in PRESET_NAMES.split(", ") {
            let p = ViewPreset::from_name(name).unwrap();
            assert_eq!(p.name(), name);
            let (d, u) = p.dir_up_lps();
            assert_eq!(d[0] * u[0] + d[1] * u[1] + d[2] * u[2], 0.0);
            assert_eq!(norm(d), 1.0);
        }
        assert_eq!(ViewPreset::from_name("ANTERIOR"), Some(ViewPreset::Anterior));
        assert_eq!(ViewPreset::from_name("sideways"), None);
    }

    #[test]
    fn presets_map_through_a_known_frame() {
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(is_identity(&id));
        assert_eq!(preset_for_axes(ViewPreset::Anterior, &id), ViewPreset::Anterior.dir_up_lps());
        // The Colin27 MRI: i → right (−x LPS), j → anterior (−y), k → superior.
        let mri = [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(!is_identity(&mri));
        let (d, u) = preset_for_axes(ViewPreset::Anterior, &mri);
        assert_eq!((d, u), ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]));
        // A permuted frame: i → superior, j → left, k → posterior.
        let perm = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let (d, u) = preset_for_axes(ViewPreset::Anterior, &perm);
        assert_eq!((d, u), ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]));
    }

    #[test]
    fn names_parse_on_the_command_line_and_in_json() {
        use clap::ValueEnum;
        for p in ViewPreset::ALL {
            assert_eq!(ViewPreset::from_str(p.name(), true), Ok(p));
            assert_eq!(serde_json::from_str::<ViewPreset>(&format!("{:?}", p.name())).unwrap(), p);
        }
        assert_eq!(ViewPreset::from_str("FRONT", true), Ok(ViewPreset::Anterior));
        assert_eq!(ViewPreset::from_str("top", true), Ok(ViewPreset::Superior));
        assert!(ViewPreset::from_str("sideways", true).is_err());
        let e = serde_json::from_str::<ViewPreset>("\"sideways\"").unwrap_err().to_string();
        assert!(e.contains("sideways") && e.contains("anterior"), "{e}");
    }
}
