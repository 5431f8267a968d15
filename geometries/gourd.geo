// Gourd: a body of revolution about the z axis with two bulbs and a waist (OpenCASCADE).
// Height 1.6; radius 0.42 at the lower bulb (z = 0.45), 0.20 at the waist (z = 0.95), 0.30 at
// the upper bulb (z = 1.25); the profile is a spline through the points below.
SetFactory("OpenCASCADE");
Point(1) = {0, 0, 0};
Point(2) = {0.22, 0, 0.02};
Point(3) = {0.38, 0, 0.18};
Point(4) = {0.42, 0, 0.45};
Point(5) = {0.36, 0, 0.72};
Point(6) = {0.20, 0, 0.95};
Point(7) = {0.27, 0, 1.12};
Point(8) = {0.30, 0, 1.25};
Point(9) = {0.25, 0, 1.45};
Point(10) = {0.10, 0, 1.58};
Point(11) = {0, 0, 1.6};
Spline(1) = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11};
Line(2) = {11, 1};
Curve Loop(1) = {1, 2};
Plane Surface(1) = {1};
Extrude { {0, 0, 1}, {0, 0, 0}, 2 * Pi } { Surface{1}; }
Physical Volume("gourd", 1) = {1};
