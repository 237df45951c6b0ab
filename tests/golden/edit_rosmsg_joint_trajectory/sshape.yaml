header:
  stamp:
    sec: 1700000000
    nanosec: 5
  frame_id: "base_link"
joint_names:
- x
- y
points:
- positions: [36.71506530743163, 41.0344847553648]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 0}
- positions: [36.69851343507395, 41.0344847553648]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 46706509}
- positions: [36.65544280466652, 41.03448475536486]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 93413018}
- positions: [36.560215746868096, 41.03448475536483]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 140119527}
- positions: [36.316935859121756, 41.03448475536476]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 186826036}
- positions: [35.83943498555527, 41.03448475536473]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 233532544}
- positions: [35.094638295661284, 41.0344886209506]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 280239053}
- positions: [34.07711076856681, 41.04614876954655]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 326945562}
- positions: [32.82413839942609, 41.08684517970801]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 373652071}
- positions: [31.43189251835888, 41.16306880703917]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 420358580}
- positions: [29.983816918416238, 41.27332210258898]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 467065089}
- positions: [28.519456435599096, 41.41179892044015]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 513771598}
- positions: [27.074672756101563, 41.54436666454579]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 560478107}
- positions: [25.652170058217038, 41.6476506840942]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 607184616}
- positions: [24.229633035781347, 41.714328996196826]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 653891124}
- positions: [22.76980718434531, 41.748056348911476]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 700597633}
- positions: [21.267838295909527, 41.754387996686944]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 747304142}
- positions: [19.72192722799059, 41.754387996686944]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 794010651}
- positions: [18.107926971392686, 41.754387996686944]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 840717160}
- positions: [16.418537350654518, 41.754387996686944]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 887423669}
- positions: [14.695556507498651, 41.75435017779236]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 934130178}
- positions: [12.934810689425163, 41.738021748373285]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 0, nanosec: 980836687}
- positions: [11.121568821586749, 41.67048946544725]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 27543195}
- positions: [9.275044195232184, 41.50959759676786]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 74249704}
- positions: [7.457347559077803, 41.18707736469243]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 120956213}
- positions: [5.655523850172514, 40.64534838250033]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 167662722}
- positions: [3.9170292980168853, 39.859682475118674]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 214369231}
- positions: [2.2631817215404766, 38.82316809043259]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 261075740}
- positions: [0.7375266152574227, 37.52183366232191]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 307782249}
- positions: [-0.6304202873964329, 36.02008021479004]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 354488758}
- positions: [-1.7436756172839551, 34.4166972746395]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 401195267}
- positions: [-2.582285880051117, 32.78515376442836]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 447901775}
- positions: [-3.1032788872045245, 31.1822205357242]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 494608284}
- positions: [-3.306391115397723, 29.689254035543144]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 541314793}
- positions: [-3.209494455029791, 28.322282083737107]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 588021302}
- positions: [-2.8938209086166182, 27.057542993501656]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 634727811}
- positions: [-2.363368423703463, 25.87139416355079]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 681434320}
- positions: [-1.649835191237159, 24.795497094115916]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 728140829}
- positions: [-0.7515274495941213, 23.822887692257083]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 774847338}
- positions: [0.2929771176552123, 22.964978638107098]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 821553847}
- positions: [1.4982613758302818, 22.217500288443517]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 868260355}
- positions: [2.854094856876401, 21.609539958342523]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 914966864}
- positions: [4.374838454403658, 21.111334256684486]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 1, nanosec: 961673373}
- positions: [6.04168224747724, 20.707592310015727]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 8379882}
- positions: [7.874229075375197, 20.377292031363766]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 55086391}
- positions: [9.842562718464919, 20.108725575546487]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 101792900}
- positions: [11.909948743902135, 19.87940417368999]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 148499409}
- positions: [14.00756055423382, 19.69580037908179]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 195205918}
- positions: [16.13462005710086, 19.56706069889347]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 241912427}
- positions: [18.236254680902107, 19.473734143517873]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 288618935}
- positions: [20.316400021660755, 19.39480135473501]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 335325444}
- positions: [22.351720359048173, 19.316928683626102]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 382031953}
- positions: [24.37532969656776, 19.214358703796577]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 428738462}
- positions: [26.321056283788877, 19.036387995806507]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 475444971}
- positions: [28.16971510387954, 18.76769874319193]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 522151480}
- positions: [29.88048669036263, 18.400794023687624]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 568857989}
- positions: [31.42527849124744, 17.906125362351403]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 615564498}
- positions: [32.75370960503311, 17.29517511813559]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 662271007}
- positions: [33.86988518170226, 16.60352318394706]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 708977515}
- positions: [34.79683987399393, 15.85631095734702]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 755684024}
- positions: [35.55255414400992, 15.052977313768238]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 802390533}
- positions: [36.16025583923118, 14.183187025663656]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 849097042}
- positions: [36.65224284215283, 13.232839591256052]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 895803551}
- positions: [37.06065864847584, 12.231197394030602]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 942510060}
- positions: [37.35575602981399, 11.176938121173052]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 2, nanosec: 989216569}
- positions: [37.506271703115814, 10.061898894428069]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 35923078}
- positions: [37.47463851502647, 8.933156401673116]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 82629586}
- positions: [37.2617365727818, 7.824892695751316]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 129336095}
- positions: [36.86787842904543, 6.732764663809888]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 176042604}
- positions: [36.32666748732758, 5.694400330762662]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 222749113}
- positions: [35.63008094702154, 4.764774306563879]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 269455622}
- positions: [34.816133626286174, 3.9531795096871747]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 316162131}
- positions: [33.91390775006184, 3.255218789708323]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 362868640}
- positions: [32.94555062997405, 2.654341325952984]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 409575149}
- positions: [31.9088061169397, 2.1430354076003653]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 456281658}
- positions: [30.839862718380957, 1.7201539285457699]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 502988166}
- positions: [29.7409074078317, 1.3560955193196804]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 549694675}
- positions: [28.574515588812858, 1.002902909951061]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 596401184}
- positions: [27.31600677337795, 0.6857378877306672]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 643107693}
- positions: [25.95297332329683, 0.4281310571688479]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 689814202}
- positions: [24.523719365099424, 0.20710460733587155]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 736520711}
- positions: [23.086237190106772, 0.019595668335043115]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 783227220}
- positions: [21.64320900275669, -0.11085753825448563]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 829933729}
- positions: [20.203064922762167, -0.19466902598252744]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 876640238}
- positions: [18.791333451263185, -0.2646891157151856]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 923346746}
- positions: [17.374313526708335, -0.29557041111223015]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 3, nanosec: 970053255}
- positions: [15.825374061076246, -0.2518286946094932]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 16759764}
- positions: [14.135431467846232, -0.13721793473152388]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 63466273}
- positions: [12.275269358672048, 0.006739926793876805]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 110172782}
- positions: [10.269199186881863, 0.14900332260301496]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 156879291}
- positions: [8.172421444928403, 0.26503180807237925]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 203585800}
- positions: [6.093336963178842, 0.3331432889421251]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 250292309}
- positions: [4.133377540713397, 0.3581566386703656]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 296998818}
- positions: [2.432618994009971, 0.3598777240072337]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 343705326}
- positions: [1.1183856247183286, 0.3580325723959348]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 390411835}
- positions: [0.19289468398777387, 0.34900698476116077]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 437118344}
- positions: [-0.34356147161081196, 0.32460809516933864]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 483824853}
- positions: [-0.5394958865742723, 0.2801835424484125]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 530531362}
- positions: [-0.49654202684004645, 0.2128919732731731]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 577237871}
- positions: [-0.31860980001451367, 0.11873721778299995]
  velocities: []
  accelerations: []
  effort: []
  time_from_start: {sec: 4, nanosec: 623944380}
