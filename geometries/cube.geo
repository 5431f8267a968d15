// The unit cube [0,1]^3 (OpenCASCADE kernel): the paper's first container.
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 1, 1, 1};
Physical Surface("bottom", 1) = {5};
Physical Surface("top", 2) = {6};
Physical Surface("sides", 3) = {1, 2, 3, 4};
Physical Volume("cube", 10) = {1};
