joint_trajectory:
  header:
    stamp:
      sec: 1700000000
      nanosec: 5
    frame_id: "base_link"
  joint_names:
  - x
  - y
  points:
  - positions: [-25.0, 0.0]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 0}
  - positions: [-24.973218121014813, 0.004287845258532208]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 46706509}
  - positions: [-24.85393601041269, 0.03875795947216076]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 93413018}
  - positions: [-24.638550836633136, 0.09229855600053227]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 140119527}
  - positions: [-24.303853225672917, 0.127832331775509]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 186826036}
  - positions: [-23.829348587482173, 0.11187725135678939]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 233532544}
  - positions: [-23.209360090053053, 0.030571898095516303]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 280239053}
  - positions: [-22.450229076573592, -0.12298096977511719]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 326945562}
  - positions: [-21.572335436778843, -0.3414885349727328]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 373652071}
  - positions: [-20.608467463957954, -0.592857017497531]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 420358580}
  - positions: [-19.584909368262274, -0.8474670645314664]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 467065089}
  - positions: [-18.514102501234767, -1.0907206928835143]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 513771598}
  - positions: [-17.396991782555467, -1.3014762650884588]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 560478107}
  - positions: [-16.229244944781158, -1.4738482958616252]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 607184616}
  - positions: [-15.00548031681625, -1.615677439083031]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 653891124}
  - positions: [-13.720203934940955, -1.7433886158414253]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 700597633}
  - positions: [-12.377665896936243, -1.8619629304398888]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 747304142}
  - positions: [-10.988700440692103, -1.9795803442422288]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 794010651}
  - positions: [-9.55246070798945, -2.108568662971977]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 840717160}
  - positions: [-8.07046116494171, -2.2532626865976626]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 887423669}
  - positions: [-6.557903775409494, -2.3998413987103926]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 934130178}
  - positions: [-5.011168927974985, -2.5469486308058826]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 0, nanosec: 980836687}
  - positions: [-3.4167945217079496, -2.6919224606264938]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 27543195}
  - positions: [-1.7681144319040865, -2.8175350447571317]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 74249704}
  - positions: [-0.06078298718709618, -2.883417770015808]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 120956213}
  - positions: [1.7265433910933465, -2.8799268151072077]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 167662722}
  - positions: [3.5862085954638028, -2.784259964295208]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 214369231}
  - positions: [5.511266267087956, -2.588246915290459]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 261075740}
  - positions: [7.491176316591465, -2.273532503267197]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 307782249}
  - positions: [9.490349673644232, -1.8488173530412695]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 354488758}
  - positions: [11.441660657507171, -1.307464603052857]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 401195267}
  - positions: [13.308837432586941, -0.6642393002094487]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 447901775}
  - positions: [15.055355625759328, 0.07926032324021115]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 494608284}
  - positions: [16.647523132064784, 0.898791290482456]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 541314793}
  - positions: [18.08085224871901, 1.7816390579762036]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 588021302}
  - positions: [19.383241678328126, 2.7027768280106326]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 634727811}
  - positions: [20.560993023403363, 3.6656879563629055]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 681434320}
  - positions: [21.607699237755952, 4.648185348231119]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 728140829}
  - positions: [22.521909708693222, 5.65120150620107]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 774847338}
  - positions: [23.306620550385084, 6.655657557921687]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 821553847}
  - positions: [23.95578850346991, 7.666497512849266]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 868260355}
  - positions: [24.457967037599573, 8.670186458680817]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 914966864}
  - positions: [24.816596560382706, 9.67870070701493]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 1, nanosec: 961673373}
  - positions: [25.03902558558736, 10.687718903530934]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 8379882}
  - positions: [25.124001169667643, 11.708715259621552]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 55086391}
  - positions: [25.080646992718208, 12.732263979699448]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 101792900}
  - positions: [24.923973744448233, 13.749428007572508]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 148499409}
  - positions: [24.667244583786758, 14.73132798300496]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 195205918}
  - positions: [24.303744704895216, 15.673487029382791]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 241912427}
  - positions: [23.85242379079008, 16.559417050754078]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 288618935}
  - positions: [23.316400021660755, 17.39480135473501]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 335325444}
  - positions: [22.703561558524157, 18.173099800566725]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 382031953}
  - positions: [22.017859844596153, 18.9153679016162]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 428738462}
  - positions: [21.30017249329181, 19.612929618918223]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 475444971}
  - positions: [20.565187450810292, 20.2645990211774]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 522151480}
  - positions: [19.830739648619016, 20.859012220295135]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 568857989}
  - positions: [19.119262011195854, 21.395662563647356]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 615564498}
  - positions: [18.444243531181, 21.854356147954256]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 662271007}
  - positions: [17.79506249045763, 22.228310771222155]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 708977515}
  - positions: [17.15967242024441, 22.520652994182807]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 755684024}
  - positions: [16.53693616407923, 22.739814097763198]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 802390533}
  - positions: [15.927864434390184, 22.898892219538197]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 849097042}
  - positions: [15.33232837371962, 23.015388254405572]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 895803551}
  - positions: [14.73421658881667, 23.09464510715874]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 942510060}
  - positions: [14.145992220170955, 23.127667757313937]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 2, nanosec: 989216569}
  - positions: [13.58306954893441, 23.106809837999574]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 35923078}
  - positions: [13.042207143278738, 23.006679997645843]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 82629586}
  - positions: [12.514199871639102, 22.81969423941727]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 129336095}
  - positions: [12.004238728871886, 22.54880972506277]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 176042604}
  - positions: [11.492713227263279, 22.19757436482126]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 222749113}
  - positions: [10.965218394231636, 21.74931150213943]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 269455622}
  - positions: [10.411384487711379, 21.217106624947988]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 316162131}
  - positions: [9.8283939510044, 20.61456438113489]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 362868640}
  - positions: [9.219856129466109, 19.95611811052901]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 409575149}
  - positions: [8.592849863582053, 19.244659895185254]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 456281658}
  - positions: [7.9413733845566234, 18.49551368758336]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 502988166}
  - positions: [7.279429300214939, 17.719377998645424]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 549694675}
  - positions: [6.638858091445629, 16.917434527659772]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 596401184}
  - positions: [6.020921236513444, 16.075170063265837]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 643107693}
  - positions: [5.4240581638609635, 15.183062271667914]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 689814202}
  - positions: [4.849744688259626, 14.263309094689156]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 736520711}
  - positions: [4.286602442149146, 13.339827124976296]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 783227220}
  - positions: [3.7288570372933827, 12.408668655479346]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 829933729}
  - positions: [3.1816777865308965, 11.477485014460928]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 876640238}
  - positions: [2.653754279165918, 10.56650769886924]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 923346746}
  - positions: [2.14879669722636, 9.657837967987502]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 3, nanosec: 970053255}
  - positions: [1.6927021970682503, 8.696404134406558]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 16759764}
  - positions: [1.2930661488797153, 7.681526421406197]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 63466273}
  - positions: [0.977060130662303, 6.615624179777995]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 110172782}
  - positions: [0.7530449025747998, 5.517974367807196]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 156879291}
  - positions: [0.618358648215354, 4.417455388083824]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 203585800}
  - positions: [0.5544369982114077, 3.361809232387444]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 250292309}
  - positions: [0.5348664137038668, 2.388806934971884]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 296998818}
  - positions: [0.5169105368002285, 1.5463188973301314]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 343705326}
  - positions: [0.46142097901743107, 0.8775252243912277]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 390411835}
  - positions: [0.3727878216202196, 0.38588358509081644]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 437118344}
  - positions: [0.25763044847540506, 0.0754179970940081]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 483824853}
  - positions: [0.1348795120044315, -0.06887255183264251]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 530531362}
  - positions: [0.037620261474458516, -0.08212616881490664]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 577237871}
  - positions: [0.0, 0.0]
    velocities: []
    accelerations: []
    effort: []
    time_from_start: {sec: 4, nanosec: 623944380}
multi_dof_joint_trajectory: {"header": {"stamp": {"sec": 1700000000, "nanosec": 5}, "frame_id": ""}, "joint_names": [], "points": []}
