// Axle sleeve (OpenCASCADE), length 1.2 along z, outer radius 0.5, bore radius 0.25, with
// - a step: outer radius 0.42 for z > 0.9;
// - an external groove: radius 0.44 for 0.30 < z < 0.40;
// - an internal groove in the bore: radius 0.29 for 0.55 < z < 0.65;
// - a keyway along the bore: 0.10 wide, cut 0.06 beyond the bore radius, full length;
// - 0.04 x 45 degree chamfers on the outer edge at z = 0 and z = 1.2.
SetFactory("OpenCASCADE");
Cylinder(1) = {0, 0, 0, 0, 0, 0.9, 0.5};
Cylinder(2) = {0, 0, 0.9, 0, 0, 0.3, 0.42};
BooleanUnion(3) = { Volume{1}; Delete; }{ Volume{2}; Delete; };
// outer groove: a ring removed between r = 0.44 and 0.5
Cylinder(4) = {0, 0, 0.30, 0, 0, 0.10, 0.6};
Cylinder(5) = {0, 0, 0.30, 0, 0, 0.10, 0.44};
BooleanDifference(6) = { Volume{4}; Delete; }{ Volume{5}; Delete; };
// chamfers: cones that trim the outer edges
Cone(7) = {0, 0, -0.01, 0, 0, 0.06, 0.45, 0.51};
Cylinder(8) = {0, 0, -0.01, 0, 0, 0.06, 0.7};
BooleanDifference(9) = { Volume{8}; Delete; }{ Volume{7}; Delete; };
Cone(10) = {0, 0, 1.15, 0, 0, 0.06, 0.43, 0.37};
Cylinder(11) = {0, 0, 1.15, 0, 0, 0.06, 0.7};
BooleanDifference(12) = { Volume{11}; Delete; }{ Volume{10}; Delete; };
// bore, inner groove and keyway
Cylinder(13) = {0, 0, -0.1, 0, 0, 1.4, 0.25};
Cylinder(14) = {0, 0, 0.55, 0, 0, 0.10, 0.29};
Box(15) = {-0.05, 0, -0.1, 0.10, 0.31, 1.4};
v() = BooleanDifference{ Volume{3}; Delete; }{ Volume{6, 9, 12, 13, 14, 15}; Delete; };
Physical Volume("sleeve", 1) = {v()};
