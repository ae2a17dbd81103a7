//! Arena layouts: the flat's size, the boxes standing in it, the start pose and the goal. The
//! layouts shipped live in `actors/envs/layouts/*.toml` and are built in; any other path loads too.

use serde::Deserialize;

/// Thickness of the boundary walls, which stand just outside the flat.
pub const WALL_THICKNESS: f32 = 0.2;

/// The layouts shipped with BPA, by name.
pub const BUILT_IN: [(&str, &str); 4] = [
    ("rooms", include_str!("../../layouts/rooms.toml")),
    ("open", include_str!("../../layouts/open.toml")),
    ("corridor", include_str!("../../layouts/corridor.toml")),
    ("flat", include_str!("../../layouts/flat.toml")),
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

impl Layout {
    /// A built-in layout by name, or a layout file by path.
    pub fn load(name_or_path: &str) -> Result<Layout, String> {
        if let Some((_, text)) = BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            return Layout::parse(text, name_or_path);
        }
        if !name_or_path.ends_with(".toml") {
            let names: Vec<&str> = BUILT_IN.iter().map(|(n, _)| *n).collect();
            return Err(format!(
                "no layout `{name_or_path}`: name one of {} or give a .toml file",
                names.join(", ")
            ));
        }
        let text = std::fs::read_to_string(name_or_path)
            .map_err(|e| format!("layout {name_or_path}: {e}"))?;
        Layout::parse(&text, name_or_path)
    }

    /// Parses and checks a layout; errors name the file and the field.
    pub fn parse(text: &str, origin: &str) -> Result<Layout, String> {
        let layout: Layout = toml::from_str(text).map_err(|e| format!("layout {origin}: {e}"))?;
        layout
            .check()
            .map_err(|e| format!("layout {origin}: {e}"))?;
        Ok(layout)
    }

    fn check(&self) -> Result<(), String> {
        let [w, h] = self.size;
        if !(w > 1.0 && h > 1.0 && w <= 100.0 && h <= 100.0) {
            return Err(format!(
                "size {w} x {h}: each side must lie in (1, 100] metres"
            ));
        }
        let inside = |p: [f32; 2]| p[0] > 0.0 && p[0] < w && p[1] > 0.0 && p[1] < h;
        if !inside(self.start) {
            return Err("start: must lie inside the flat".into());
        }
        if !inside(self.goal) {
            return Err("goal: must lie inside the flat".into());
        }
        if self.goal_radius.is_nan() || self.goal_radius <= 0.0 {
            return Err("goal_radius: must be positive".into());
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            if !(o.min[0] < o.max[0] && o.min[1] < o.max[1]) {
                return Err(format!(
                    "obstacles[{i}]: min must be below max on both axes"
                ));
            }
            if o.contains(self.start[0], self.start[1]) {
                return Err(format!("obstacles[{i}]: covers the start"));
            }
            if o.contains(self.goal[0], self.goal[1]) {
                return Err(format!("obstacles[{i}]: covers the goal"));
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
        assert!(
            Layout::parse(&bad, "x.toml")
                .unwrap_err()
                .contains("goal_radius")
        );
        let bad = base.replace("start = [1.0, 9.0]", "start = [3.0, 6.0]");
        assert!(
            Layout::parse(&bad, "x.toml")
                .unwrap_err()
                .contains("covers the start")
        );
        assert!(
            Layout::load("nowhere")
                .unwrap_err()
                .contains("rooms, open, corridor")
        );
        let bad = format!("{base}\nsurprise = 1\n");
        assert!(
            Layout::parse(&bad, "x.toml")
                .unwrap_err()
                .contains("surprise")
        );
    }
}
