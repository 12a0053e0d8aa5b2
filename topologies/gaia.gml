graph [
  name "gaia"
  distance_unit "km"
  node [
    id 0
    label "Virginia"
    lat 38.95
    lon -77.45
  ]
  node [
    id 1
    label "California"
    lat 37.35
    lon -121.96
  ]
  node [
    id 2
    label "Oregon"
    lat 45.84
    lon -119.7
  ]
  node [
    id 3
    label "Dublin"
    lat 53.35
    lon -6.26
  ]
  node [
    id 4
    label "Frankfurt"
    lat 50.11
    lon 8.68
  ]
  node [
    id 5
    label "Tokyo"
    lat 35.68
    lon 139.69
  ]
  node [
    id 6
    label "Seoul"
    lat 37.57
    lon 126.98
  ]
  node [
    id 7
    label "Singapore"
    lat 1.35
    lon 103.82
  ]
  node [
    id 8
    label "Sydney"
    lat -33.87
    lon 151.21
  ]
  node [
    id 9
    label "Mumbai"
    lat 19.08
    lon 72.88
  ]
  node [
    id 10
    label "Sao Paulo"
    lat -23.55
    lon -46.63
  ]
  edge [
    source 0
    target 1
    distance 3560.859824767453
  ]
  edge [
    source 0
    target 2
    distance 3617.1058525455455
  ]
  edge [
    source 0
    target 3
    distance 5683.746538162422
  ]
  edge [
    source 0
    target 4
    distance 6774.62010172149
  ]
  edge [
    source 0
    target 5
    distance 11032.403521116341
  ]
  edge [
    source 0
    target 6
    distance 11331.528778910633
  ]
  edge [
    source 0
    target 7
    distance 15737.083172377323
  ]
  edge [
    source 0
    target 8
    distance 15550.74835546916
  ]
  edge [
    source 0
    target 9
    distance 13113.161300492078
  ]
  edge [
    source 0
    target 10
    distance 7500.898168816753
  ]
  edge [
    source 1
    target 2
    distance 825.4130940774442
  ]
  edge [
    source 1
    target 3
    distance 8111.218768362535
  ]
  edge [
    source 1
    target 4
    distance 9096.865584257743
  ]
  edge [
    source 1
    target 5
    distance 8620.547632468602
  ]
  edge [
    source 1
    target 6
    distance 9370.063077937788
  ]
  edge [
    source 1
    target 7
    distance 13930.612571776204
  ]
  edge [
    source 1
    target 8
    distance 12160.544494528913
  ]
  edge [
    source 1
    target 9
    distance 13727.28776621854
  ]
  edge [
    source 1
    target 10
    distance 10079.072989313954
  ]
  edge [
    source 2
    target 3
    distance 7551.970732123231
  ]
  edge [
    source 2
    target 4
    distance 8488.896086335717
  ]
  edge [
    source 2
    target 5
    distance 8028.469388699873
  ]
  edge [
    source 2
    target 6
    distance 8700.031091458462
  ]
  edge [
    source 2
    target 7
    distance 13325.366070623815
  ]
  edge [
    source 2
    target 8
    distance 12383.076161347562
  ]
  edge [
    source 2
    target 9
    distance 12902.319229980723
  ]
  edge [
    source 2
    target 10
    distance 10610.577959918295
  ]
  edge [
    source 3
    target 4
    distance 1091.0035398064083
  ]
  edge [
    source 3
    target 5
    distance 9611.133798789571
  ]
  edge [
    source 3
    target 6
    distance 8974.589549377932
  ]
  edge [
    source 3
    target 7
    distance 11203.776982156216
  ]
  edge [
    source 3
    target 8
    distance 17207.312372624874
  ]
  edge [
    source 3
    target 9
    distance 7620.843594967312
  ]
  edge [
    source 3
    target 10
    distance 9366.555606476215
  ]
  edge [
    source 4
    target 5
    distance 9358.521215366647
  ]
  edge [
    source 4
    target 6
    distance 8571.5714609335
  ]
  edge [
    source 4
    target 7
    distance 10260.83044153216
  ]
  edge [
    source 4
    target 8
    distance 16478.1341044152
  ]
  edge [
    source 4
    target 9
    distance 6578.168093870104
  ]
  edge [
    source 4
    target 10
    distance 9807.409376220698
  ]
  edge [
    source 5
    target 6
    distance 1161.2277477992284
  ]
  edge [
    source 5
    target 7
    distance 5311.118309037953
  ]
  edge [
    source 5
    target 8
    distance 7789.739742827469
  ]
  edge [
    source 5
    target 9
    distance 6751.3514540143415
  ]
  edge [
    source 5
    target 10
    distance 18528.65557840507
  ]
  edge [
    source 6
    target 7
    distance 4658.7421490548095
  ]
  edge [
    source 6
    target 8
    distance 8296.033168577038
  ]
  edge [
    source 6
    target 9
    distance 5613.893433078432
  ]
  edge [
    source 6
    target 10
    distance 18337.930813275976
  ]
  edge [
    source 7
    target 8
    distance 6301.111688839916
  ]
  edge [
    source 7
    target 9
    distance 3899.1833741194805
  ]
  edge [
    source 7
    target 10
    distance 16000.059238393498
  ]
  edge [
    source 8
    target 9
    distance 10144.778814121693
  ]
  edge [
    source 8
    target 10
    distance 13377.864263189238
  ]
  edge [
    source 9
    target 10
    distance 13772.602629233716
  ]
]
