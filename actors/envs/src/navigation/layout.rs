//! Arena layouts: the flat's size, the boxes standing in it, the start pose and the goal. The
//! layouts shipped live in `actors/envs/layouts/*.toml` and are built in; any other path loads too.

use serde::Deserialize;

/// Thickness of the boundary walls, which stand just outside the flat.
pub const WALL_THICKNESS: f32 = 0.2;

/// The layouts shipped with BPA, by name.
pub const BUILT_IN: [(&str, &str); 5] = [
    ("rooms", include_str!("../../layouts/rooms.toml")),
    ("open", include_str!("../../layouts/open.toml")),
    ("corridor", include_str!("../../layouts/corridor.toml")),
    ("flat", include_str!("../../layouts/flat.toml")),
    ("mybot", include_str!("../../layouts/mybot.toml")),
];

/// An axis-aligned box, metres.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// The lower-left corner, metres.
    pub min: [f32; 2],
    /// The upper-right corner, metres.
    pub max: [f32; 2],
}

impl Obstacle {
    /// Whether the point (`x`, `y`) lies in the box.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.min[0] && x <= self.max[0] && y >= self.min[1] && y <= self.max[1]
    }
}

/// A flat: its size, the start, the goal and the boxes in the way (a `.toml` of
/// `actors/envs/layouts/`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// The layout's name.
    pub name: String,
    /// Width and height of the flat, metres; x to the right, y up, origin bottom-left.
    pub size: [f32; 2],
    /// The robot's start, metres (jittered at each reset).
    pub start: [f32; 2],
    /// Its heading at the start, degrees counter-clockwise from +x.
    pub start_heading_deg: f32,
    /// The goal's centre, metres.
    pub goal: [f32; 2],
    /// The goal is reached within this distance, metres.
    pub goal_radius: f32,
    /// Axis-aligned boxes (tables, walls between rooms).
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
}

/// Why a layout could not be had.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LayoutError {
    /// Neither a built-in name nor a `.toml` path.
    #[error("no layout `{name}`: name one of {known} or give a .toml file")]
    Unknown {
        /// What was asked for.
        name: String,
        /// The built-in names.
        known: String,
    },
    /// The file could not be read.
    #[error("layout {path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// The system's error.
        message: String,
    },
    /// Not the TOML of a layout.
    #[error("layout {origin}: {message}")]
    Parse {
        /// The file or built-in name.
        origin: String,
        /// The parser's error, naming the field.
        message: String,
    },
    /// A value out of range.
    #[error("layout {origin}: {detail}")]
    Invalid {
        /// The file or built-in name.
        origin: String,
        /// The field (`goal_radius`, `obstacles[2]`).
        field: String,
        /// What is wrong, starting with the field.
        detail: String,
    },
}

impl Layout {
    /// A built-in layout by name, or a layout file by path.
    pub fn load(name_or_path: &str) -> Result<Layout, LayoutError> {
        if let Some((_, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Layout::parse(text, name_or_path);
        }
        if !name_or_path.ends_with(".toml") {
            let names: Vec<&str> = BUILT_IN.iter().map(|(n, _)| *n).collect();
            return Err(LayoutError::Unknown {
                name: name_or_path.to_string(),
                known: names.join(", "),
            });
        }
        let text = std::fs::read_to_string(name_or_path).map_err(|e| LayoutError::Read {
            path: name_or_path.to_string(),
            message: e.to_string(),
        })?;
        Layout::parse(&text, name_or_path)
    }

    /// Parses and checks a layout; errors name the file and the field.
    pub fn parse(text: &str, origin: &str) -> Result<Layout, LayoutError> {
        let layout: Layout = toml::from_str(text).map_err(|e| LayoutError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        layout
            .check()
            .map_err(|(field, detail)| LayoutError::Invalid {
                origin: origin.to_string(),
                field,
                detail,
            })?;
        Ok(layout)
    }

    /// The first value out of range: its field, and what is wrong (starting with the field).
    fn check(&self) -> Result<(), (String, String)> {
        let bad = |field: &str, detail: String| Err((field.to_string(), detail));
        let [w, h] = self.size;
        if !(w > 1.0 && h > 1.0 && w <= 100.0 && h <= 100.0) {
            return bad(
                "size",
                format!("size {w} x {h}: each side must lie in (1, 100] metres"),
            );
        }
        let inside = |p: [f32; 2]| p[0] > 0.0 && p[0] < w && p[1] > 0.0 && p[1] < h;
        if !inside(self.start) {
            return bad("start", "start: must lie inside the flat".into());
        }
        if !inside(self.goal) {
            return bad("goal", "goal: must lie inside the flat".into());
        }
        if self.goal_radius.is_nan() || self.goal_radius <= 0.0 {
            return bad("goal_radius", "goal_radius: must be positive".into());
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            let field = format!("obstacles[{i}]");
            if !(o.min[0] < o.max[0] && o.min[1] < o.max[1]) {
                return bad(
                    &field,
                    format!("{field}: min must be below max on both axes"),
                );
            }
            if o.contains(self.start[0], self.start[1]) {
                return bad(&field, format!("{field}: covers the start"));
            }
            if o.contains(self.goal[0], self.goal[1]) {
                return bad(&field, format!("{field}: covers the goal"));
            }
        }
        Ok(())
    }

    /// Every solid box: the obstacles and the four boundary walls (outside the flat).
    pub fn solids(&self) -> Vec<Obstacle> {
        let [w, h] = self.size;
        let t = WALL_THICKNESS;
        let mut all = self.obstacles.clone();
        all.push(Obstacle {
            min: [-t, -t],
            max: [w + t, 0.0],
        });
        all.push(Obstacle {
            min: [-t, h],
            max: [w + t, h + t],
        });
        all.push(Obstacle {
            min: [-t, 0.0],
            max: [0.0, h],
        });
        all.push(Obstacle {
            min: [w, 0.0],
            max: [w + t, h],
        });
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_layout_parses() {
        for (name, _) in BUILT_IN {
            let l = Layout::load(name).unwrap();
            assert_eq!(l.name, name);
            assert_eq!(l.solids().len(), l.obstacles.len() + 4);
        }
    }

    #[test]
    fn bad_layouts_name_the_field() {
        let base = include_str!("../../layouts/open.toml");
        let bad = base.replace("goal_radius = 0.6", "goal_radius = -1.0");
        let e = Layout::parse(&bad, "x.toml").unwrap_err();
        assert!(
            matches!(&e, LayoutError::Invalid { field, .. } if field == "goal_radius"),
            "{e:?}"
        );
        assert!(e.to_string().contains("x.toml: goal_radius"), "{e}");
        let bad = base.replace("start = [1.0, 9.0]", "start = [3.0, 6.0]");
        let e = Layout::parse(&bad, "x.toml").unwrap_err();
        assert!(
            matches!(&e, LayoutError::Invalid { field, .. } if field.starts_with("obstacles[")),
            "{e:?}"
        );
        assert!(e.to_string().contains("covers the start"), "{e}");
        let e = Layout::load("nowhere").unwrap_err();
        assert!(matches!(e, LayoutError::Unknown { .. }), "{e:?}");
        assert!(e.to_string().contains("rooms, open, corridor"), "{e}");
        let bad = format!("{base}\nsurprise = 1\n");
        let e = Layout::parse(&bad, "x.toml").unwrap_err();
        assert!(matches!(e, LayoutError::Parse { .. }), "{e:?}");
        assert!(e.to_string().contains("surprise"), "{e}");
    }
}
