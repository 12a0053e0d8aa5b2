graph [
  name "outpost"
  distance_unit "km"
  node [ id 0 label "A" ]
  node [ id 1 label "B" ]
  node [ id 2 label "C" ]
  node [ id 3 label "Far" ]
  edge [ source 0 target 1 distance 100.0 ]
  edge [ source 1 target 2 distance 120.0 ]
  edge [ source 2 target 0 distance 140.0 ]
  edge [ source 2 target 3 distance 2000.0 ]
  edge [ source 0 target 3 distance 2100.0 ]
]
