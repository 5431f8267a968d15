// Button: a disc of radius 1.0 and thickness 0.4 with four cylindrical through holes of radius
// 0.12 centred at (+-0.3, +-0.3) (OpenCASCADE). Volume = pi (1 - 4 * 0.12^2) * 0.4 = 1.1843.
SetFactory("OpenCASCADE");
Cylinder(1) = {0, 0, 0, 0, 0, 0.4, 1.0};
Cylinder(2) = {0.3, 0.3, -0.1, 0, 0, 0.6, 0.12};
Cylinder(3) = {-0.3, 0.3, -0.1, 0, 0, 0.6, 0.12};
Cylinder(4) = {-0.3, -0.3, -0.1, 0, 0, 0.6, 0.12};
Cylinder(5) = {0.3, -0.3, -0.1, 0, 0, 0.6, 0.12};
BooleanDifference(6) = { Volume{1}; Delete; }{ Volume{2:5}; Delete; };
Physical Volume("button", 1) = {6};
