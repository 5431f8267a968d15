// A non-convex part with a through hole: an L-shaped bracket (OpenCASCADE kernel).
// Foot 1.0 x 0.6 x 0.25, upright 0.25 x 0.6 x 0.55 on its left end (total height 0.8), a hole
// of radius 0.12 through the foot. Volume = 0.15 + 0.0825 - pi * 0.12^2 * 0.25 = 0.2211903.
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 1.0, 0.6, 0.25};
Box(2) = {0, 0, 0.25, 0.25, 0.6, 0.55};
Cylinder(3) = {0.65, 0.3, -0.1, 0, 0, 0.45, 0.12};
BooleanUnion(4) = { Volume{1}; Delete; }{ Volume{2}; Delete; };
BooleanDifference(5) = { Volume{4}; Delete; }{ Volume{3}; Delete; };
Physical Volume("bracket", 1) = {5};
