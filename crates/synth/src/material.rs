//! The materials of the procedural world: one per SemanticKITTI raw class the generator
//! uses (static and moving variants, lane markings, the anomaly class), with their raw ids.
//! A world voxel is a 16-bit [`Cell`]: the material in the low byte and an appearance
//! variant (paint colour, part of an object, anomaly style) in the high byte.

/// A material (= a raw SemanticKITTI class; training ids come from the dataset descriptor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Material {
    /// Free space (raw 0).
    Empty = 0,
    /// raw 40.
    Road,
    /// raw 60 (lane-marking, merged into road).
    LaneMarking,
    /// raw 44.
    Parking,
    /// raw 48.
    Sidewalk,
    /// raw 49.
    OtherGround,
    /// raw 72.
    Terrain,
    /// raw 50.
    Building,
    /// raw 51.
    Fence,
    /// raw 70.
    Vegetation,
    /// raw 71.
    Trunk,
    /// raw 80.
    Pole,
    /// raw 81.
    TrafficSign,
    /// raw 10.
    Car,
    /// raw 252 (moving-car, merged into car).
    MovingCar,
    /// raw 18.
    Truck,
    /// raw 258 (moving-truck).
    MovingTruck,
    /// raw 13 (bus, merged into other-vehicle).
    Bus,
    /// raw 20 (trailers, caravans).
    OtherVehicle,
    /// raw 259 (moving-other-vehicle).
    MovingOtherVehicle,
    /// raw 11.
    Bicycle,
    /// raw 15.
    Motorcycle,
    /// raw 30.
    Person,
    /// raw 254 (moving-person).
    MovingPerson,
    /// raw 31.
    Bicyclist,
    /// raw 253 (moving-bicyclist).
    MovingBicyclist,
    /// raw 32.
    Motorcyclist,
    /// raw 255 (moving-motorcyclist).
    MovingMotorcyclist,
    /// raw 2: a planted anomaly (the synthetic descriptor maps it to OOD id 20).
    Anomaly,
}

/// Every material in code order.
pub const MATERIALS: [Material; 29] = [
    Material::Empty,
    Material::Road,
    Material::LaneMarking,
    Material::Parking,
    Material::Sidewalk,
    Material::OtherGround,
    Material::Terrain,
    Material::Building,
    Material::Fence,
    Material::Vegetation,
    Material::Trunk,
    Material::Pole,
    Material::TrafficSign,
    Material::Car,
    Material::MovingCar,
    Material::Truck,
    Material::MovingTruck,
    Material::Bus,
    Material::OtherVehicle,
    Material::MovingOtherVehicle,
    Material::Bicycle,
    Material::Motorcycle,
    Material::Person,
    Material::MovingPerson,
    Material::Bicyclist,
    Material::MovingBicyclist,
    Material::Motorcyclist,
    Material::MovingMotorcyclist,
    Material::Anomaly,
];

impl Material {
    /// The material of a code (unknown codes are empty).
    #[inline]
    pub fn from_code(code: u8) -> Material {
        MATERIALS
            .get(usize::from(code))
            .copied()
            .unwrap_or(Material::Empty)
    }

    /// The SemanticKITTI raw id written to `.label` files.
    pub fn raw_id(self) -> u16 {
        use Material::*;
        match self {
            Empty => 0,
            Road => 40,
            LaneMarking => 60,
            Parking => 44,
            Sidewalk => 48,
            OtherGround => 49,
            Terrain => 72,
            Building => 50,
            Fence => 51,
            Vegetation => 70,
            Trunk => 71,
            Pole => 80,
            TrafficSign => 81,
            Car => 10,
            MovingCar => 252,
            Truck => 18,
            MovingTruck => 258,
            Bus => 13,
            OtherVehicle => 20,
            MovingOtherVehicle => 259,
            Bicycle => 11,
            Motorcycle => 15,
            Person => 30,
            MovingPerson => 254,
            Bicyclist => 31,
            MovingBicyclist => 253,
            Motorcyclist => 32,
            MovingMotorcyclist => 255,
            Anomaly => 2,
        }
    }
}

/// A world voxel: material code (low byte) and appearance variant (high byte); 0 = empty.
pub type Cell = u16;

/// The empty cell.
pub const EMPTY: Cell = 0;

/// A cell of `material` with appearance `variant`.
#[inline]
pub const fn cell(material: Material, variant: u8) -> Cell {
    material as u16 | (variant as u16) << 8
}

/// The material code of a cell.
#[inline]
pub const fn code_of(c: Cell) -> u8 {
    (c & 0xFF) as u8
}

/// The appearance variant of a cell.
#[inline]
pub const fn variant_of(c: Cell) -> u8 {
    (c >> 8) as u8
}

/// Part codes in the high nibble of a vehicle's / person's variant (low nibble: colour).
pub mod part {
    /// Body paint / shirt.
    pub const BODY: u8 = 0x00;
    /// Windows.
    pub const GLASS: u8 = 0x10;
    /// Tyres.
    pub const TYRE: u8 = 0x20;
    /// Lights.
    pub const LIGHT: u8 = 0x30;
    /// Truck cargo box.
    pub const CARGO: u8 = 0x40;
    /// Skin of people.
    pub const SKIN: u8 = 0x50;
    /// Trousers.
    pub const LEGS: u8 = 0x60;
    /// Hair or helmet.
    pub const HAIR: u8 = 0x70;
    /// Frame of a two-wheeler.
    pub const FRAME: u8 = 0x80;
    /// Dark chassis / underbody.
    pub const CHASSIS: u8 = 0x90;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_cells_pack() {
        for (i, m) in MATERIALS.iter().enumerate() {
            assert_eq!(*m as usize, i);
            assert_eq!(Material::from_code(i as u8), *m);
        }
        assert_eq!(Material::from_code(200), Material::Empty);
        let c = cell(Material::Car, 0x25);
        assert_eq!((code_of(c), variant_of(c)), (Material::Car as u8, 0x25));
        let raws: std::collections::BTreeSet<u16> = MATERIALS.iter().map(|m| m.raw_id()).collect();
        assert_eq!(raws.len(), MATERIALS.len(), "raw ids are distinct");
    }
}
