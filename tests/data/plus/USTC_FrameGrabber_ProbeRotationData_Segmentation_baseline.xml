<?xml version='1.0' encoding='utf-8'?>
<TestResults>
  <AlgorithmOptions SegmentationThreshold="10" ImportSegResultsFromFile="" />
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_0">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="0" OriginalFrameIndex="0" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="224.471" SegmentationPoints="361.78 183.461 276.916 184.106 211.081 187.67 365.311 258.914 298.117 260.534 213.077 263.789" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="54.3176" Positon="213.077 263.789" />
      <Point id="1" Intensity="47.8392" Positon="365.311 258.914" />
      <Point id="2" Intensity="42.0588" Positon="298.117 260.534" />
      <Point id="3" Intensity="32.4628" Positon="227.793 162.418" />
      <Point id="4" Intensity="31.498" Positon="211.081 187.67" />
      <Point id="5" Intensity="30.5216" Positon="361.78 183.461" />
      <Point id="6" Intensity="18.2353" Positon="276.916 184.106" />
      <Point id="7" Intensity="14.3804" Positon="81.6087 172.747" />
      <Point id="8" Intensity="14.2275" Positon="330.71 154.242" />
      <Point id="9" Intensity="7.31373" Positon="99.2423 326.183" />
      <Point id="10" Intensity="6.56863" Positon="482.239 316.133" />
      <Point id="11" Intensity="5.68235" Positon="332.587 110.439" />
      <Point id="12" Intensity="2.26667" Positon="281 389" />
      <Point id="13" Intensity="2.22745" Positon="246.032 147.968" />
      <Point id="14" Intensity="1.9098" Positon="240.407 153.593" />
      <Point id="15" Intensity="1.72549" Positon="93 183.53" />
      <Point id="16" Intensity="1.12157" Positon="471 301" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_4">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="1" OriginalFrameIndex="4" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="232.341" SegmentationPoints="363.802 183.323 278.658 184.954 213.22 189.226 367.88 258.872 301.002 261.077 216.118 265.281" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="53.6549" Positon="216.118 265.281" />
      <Point id="1" Intensity="49.5686" Positon="367.88 258.872" />
      <Point id="2" Intensity="46.1294" Positon="301.002 261.077" />
      <Point id="3" Intensity="33.2628" Positon="363.802 183.323" />
      <Point id="4" Intensity="32.0549" Positon="228.897 162.699" />
      <Point id="5" Intensity="31.1216" Positon="213.22 189.226" />
      <Point id="6" Intensity="18.6039" Positon="278.658 184.954" />
      <Point id="7" Intensity="15.9922" Positon="332.236 154.684" />
      <Point id="8" Intensity="10.8392" Positon="82.8252 174.222" />
      <Point id="9" Intensity="9.23922" Positon="106.083 330.664" />
      <Point id="10" Intensity="7.73333" Positon="332.249 110.21" />
      <Point id="11" Intensity="2.42745" Positon="286.015 389" />
      <Point id="12" Intensity="1.68235" Positon="105 412" />
      <Point id="13" Intensity="1.37647" Positon="125 412" />
      <Point id="14" Intensity="1.17255" Positon="95 187" />
      <Point id="15" Intensity="1.17255" Positon="80 312" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_8">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="2" OriginalFrameIndex="8" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="228.98" SegmentationPoints="364.405 182.911 279.739 185.096 214.623 190.586 368.996 258.343 302.593 261.033 218.338 266.301" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="51.4314" Positon="218.338 266.301" />
      <Point id="1" Intensity="48.0784" Positon="368.996 258.343" />
      <Point id="2" Intensity="44.8941" Positon="302.593 261.033" />
      <Point id="3" Intensity="33.7098" Positon="364.405 182.911" />
      <Point id="4" Intensity="32.9059" Positon="229.625 163.747" />
      <Point id="5" Intensity="30.6784" Positon="214.623 190.586" />
      <Point id="6" Intensity="20.1882" Positon="279.739 185.096" />
      <Point id="7" Intensity="19.4392" Positon="332.429 154.033" />
      <Point id="8" Intensity="8.50588" Positon="108.941 333.312" />
      <Point id="9" Intensity="5.61961" Positon="85.0161 179.515" />
      <Point id="10" Intensity="5.5098" Positon="332.611 110.451" />
      <Point id="11" Intensity="1.27451" Positon="77 156" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_12">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="3" OriginalFrameIndex="12" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="217.8" SegmentationPoints="376.31 169.754 292.967 185.267 229.483 200.735 392.83 243.865 328.636 256.431 245.281 274.936" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="51.8902" Positon="392.83 243.865" />
      <Point id="1" Intensity="42.1412" Positon="245.281 274.936" />
      <Point id="2" Intensity="41.7255" Positon="81.2327 174.179" />
      <Point id="3" Intensity="40.3726" Positon="328.636 256.431" />
      <Point id="4" Intensity="32.9176" Positon="239.927 172.312" />
      <Point id="5" Intensity="32.2392" Positon="376.31 169.754" />
      <Point id="6" Intensity="31.8902" Positon="229.483 200.735" />
      <Point id="7" Intensity="26.3177" Positon="339.488 145.013" />
      <Point id="8" Intensity="19.2667" Positon="292.967 185.267" />
      <Point id="9" Intensity="7.19608" Positon="98.9335 205.2" />
      <Point id="10" Intensity="7.12942" Positon="149.019 358.041" />
      <Point id="11" Intensity="6.92549" Positon="135.774 156.497" />
      <Point id="12" Intensity="5.5451" Positon="332.601 110.459" />
      <Point id="13" Intensity="3.45098" Positon="58.1761 254.613" />
      <Point id="14" Intensity="2.92549" Positon="111.582 216.151" />
      <Point id="15" Intensity="2.54118" Positon="104 148.319" />
      <Point id="16" Intensity="2.50196" Positon="252.704 160.929" />
      <Point id="17" Intensity="1.12157" Positon="256 154" />
      <Point id="18" Intensity="1.12157" Positon="337 385" />
      <Point id="19" Intensity="1.07059" Positon="105 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_16">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="4" OriginalFrameIndex="16" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="209.627" SegmentationPoints="383.427 159.773 302.494 183.862 240.943 205.774 408.298 231.441 346.206 250.642 264.201 277.92" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="54.3568" Positon="408.298 231.441" />
      <Point id="1" Intensity="42.1686" Positon="71.7704 301.361" />
      <Point id="2" Intensity="41.2353" Positon="346.206 250.642" />
      <Point id="3" Intensity="34.4" Positon="264.201 277.92" />
      <Point id="4" Intensity="31.5216" Positon="240.943 205.774" />
      <Point id="5" Intensity="30.749" Positon="248.409 177.179" />
      <Point id="6" Intensity="29.8353" Positon="58.4856 277.304" />
      <Point id="7" Intensity="29.7412" Positon="88.9965 191.366" />
      <Point id="8" Intensity="26.8275" Positon="344.243 138.728" />
      <Point id="9" Intensity="26.7843" Positon="383.427 159.773" />
      <Point id="10" Intensity="21.3294" Positon="302.494 183.862" />
      <Point id="11" Intensity="19.6706" Positon="108.653 163.802" />
      <Point id="12" Intensity="12.3882" Positon="141.913 170.136" />
      <Point id="13" Intensity="7.89804" Positon="149.995 330.939" />
      <Point id="14" Intensity="7.76471" Positon="332.242 110.212" />
      <Point id="15" Intensity="7.25098" Positon="260.553 160.399" />
      <Point id="16" Intensity="6.34902" Positon="60.3879 256.04" />
      <Point id="17" Intensity="5.27843" Positon="177.217 370.143" />
      <Point id="18" Intensity="3.8902" Positon="124.23 232.23" />
      <Point id="19" Intensity="3.08235" Positon="368.318 377.65" />
      <Point id="20" Intensity="2.35294" Positon="73 273.125" />
      <Point id="21" Intensity="1.80784" Positon="125 412.429" />
      <Point id="22" Intensity="1.68235" Positon="105 412" />
      <Point id="23" Intensity="1.42745" Positon="136 322" />
      <Point id="24" Intensity="1.12157" Positon="370 146" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_20">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="5" OriginalFrameIndex="20" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="176.71" SegmentationPoints="388.162 151.862 310.237 182.418 249.546 209.423 419.158 221.269 358.748 245.681 279.253 279.706" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="49.5412" Positon="419.158 221.269" />
      <Point id="1" Intensity="35.6275" Positon="358.748 245.681" />
      <Point id="2" Intensity="34.7451" Positon="58.8908 257.908" />
      <Point id="3" Intensity="33.8667" Positon="59.8163 271.194" />
      <Point id="4" Intensity="29.1255" Positon="279.253 279.706" />
      <Point id="5" Intensity="28.8314" Positon="85.7519 314.36" />
      <Point id="6" Intensity="28.0902" Positon="388.162 151.862" />
      <Point id="7" Intensity="27.4549" Positon="255.549 180.272" />
      <Point id="8" Intensity="20.9019" Positon="147.173 328.964" />
      <Point id="9" Intensity="20.7451" Positon="249.546 209.423" />
      <Point id="10" Intensity="17.9333" Positon="113.43 177.421" />
      <Point id="11" Intensity="16.1961" Positon="97.1627 206.279" />
      <Point id="12" Intensity="14.349" Positon="348.463 133.923" />
      <Point id="13" Intensity="13.5804" Positon="310.237 182.418" />
      <Point id="14" Intensity="9.72157" Positon="147.553 181.235" />
      <Point id="15" Intensity="7.65098" Positon="332.259 110.22" />
      <Point id="16" Intensity="2.72549" Positon="202.538 378.62" />
      <Point id="17" Intensity="1.73333" Positon="105 412" />
      <Point id="18" Intensity="1.42745" Positon="127 316" />
      <Point id="19" Intensity="1.37647" Positon="125 412" />
      <Point id="20" Intensity="1.17255" Positon="136 245" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_24">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="6" OriginalFrameIndex="24" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="227.059" SegmentationPoints="390.642 147.908 313.561 181.677 254.943 211.117 424.321 216.003 365.28 242.763 287.4 279.948" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="70.3843" Positon="59.0236 257.915" />
      <Point id="1" Intensity="55.8745" Positon="424.321 216.003" />
      <Point id="2" Intensity="51.5333" Positon="365.28 242.763" />
      <Point id="3" Intensity="37.8392" Positon="287.4 279.948" />
      <Point id="4" Intensity="30.4353" Positon="390.642 147.908" />
      <Point id="5" Intensity="29.9804" Positon="258.782 182.256" />
      <Point id="6" Intensity="29.5804" Positon="254.943 211.117" />
      <Point id="7" Intensity="26.8706" Positon="117.042 184.574" />
      <Point id="8" Intensity="26.0275" Positon="95.2193 323.079" />
      <Point id="9" Intensity="21.7961" Positon="313.561 181.677" />
      <Point id="10" Intensity="19.5098" Positon="349.508 131.127" />
      <Point id="11" Intensity="18.5804" Positon="151.041 186.919" />
      <Point id="12" Intensity="14.9882" Positon="103.04 214.716" />
      <Point id="13" Intensity="14.1726" Positon="149.303 330.34" />
      <Point id="14" Intensity="10.4549" Positon="60.6211 269.838" />
      <Point id="15" Intensity="8.92549" Positon="269.049 163.168" />
      <Point id="16" Intensity="5.58824" Positon="332.612 110.474" />
      <Point id="17" Intensity="4.81961" Positon="133.929 320.942" />
      <Point id="18" Intensity="3.36079" Positon="166.342 339.334" />
      <Point id="19" Intensity="2.65882" Positon="141.96 251.345" />
      <Point id="20" Intensity="2.29412" Positon="175.022 343.511" />
      <Point id="21" Intensity="2.07059" Positon="84.5738 284.574" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_28">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="7" OriginalFrameIndex="28" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="220.016" SegmentationPoints="393.008 142.665 317.806 179.861 260.527 212.092 430.288 208.845 372.178 238.631 296.305 279.322" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="76.9686" Positon="59.1666 257.876" />
      <Point id="1" Intensity="60.0667" Positon="430.288 208.845" />
      <Point id="2" Intensity="49.4902" Positon="372.178 238.631" />
      <Point id="3" Intensity="36.2549" Positon="296.305 279.322" />
      <Point id="4" Intensity="32.3569" Positon="260.527 212.092" />
      <Point id="5" Intensity="32.0471" Positon="102.975 330.123" />
      <Point id="6" Intensity="30.0628" Positon="121.586 191.446" />
      <Point id="7" Intensity="28.0275" Positon="263.112 183.289" />
      <Point id="8" Intensity="27.6196" Positon="150.78 330.648" />
      <Point id="9" Intensity="23.1726" Positon="393.008 142.665" />
      <Point id="10" Intensity="20.0784" Positon="155.137 192.218" />
      <Point id="11" Intensity="18.6745" Positon="317.806 179.861" />
      <Point id="12" Intensity="16.3137" Positon="109.237 222.813" />
      <Point id="13" Intensity="15.2431" Positon="352.926 128.765" />
      <Point id="14" Intensity="9.76863" Positon="271.708 165.451" />
      <Point id="15" Intensity="7.31373" Positon="332.332 110.025" />
      <Point id="16" Intensity="2.7451" Positon="176.389 343.463" />
      <Point id="17" Intensity="1.68235" Positon="105 412" />
      <Point id="18" Intensity="1.52941" Positon="122 313" />
      <Point id="19" Intensity="1.37647" Positon="342 125" />
      <Point id="20" Intensity="1.37647" Positon="125 412" />
      <Point id="21" Intensity="1.32549" Positon="149 257" />
      <Point id="22" Intensity="1.27451" Positon="226 384" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_32">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="8" OriginalFrameIndex="32" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="216.078" SegmentationPoints="394.683 139.053 320.791 179.184 264.743 213.521 434.011 204.543 377.214 236.2 303.52 279.433" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="70.9882" Positon="59.6022 258.821" />
      <Point id="1" Intensity="53.0157" Positon="434.011 204.543" />
      <Point id="2" Intensity="52.1961" Positon="377.214 236.2" />
      <Point id="3" Intensity="47.2667" Positon="112.783 337.275" />
      <Point id="4" Intensity="37.1961" Positon="303.52 279.433" />
      <Point id="5" Intensity="34.2353" Positon="267.258 182.933" />
      <Point id="6" Intensity="32.8314" Positon="124.304 197.714" />
      <Point id="7" Intensity="29.1608" Positon="264.743 213.521" />
      <Point id="8" Intensity="23.0118" Positon="394.683 139.053" />
      <Point id="9" Intensity="21.498" Positon="320.791 179.184" />
      <Point id="10" Intensity="19.8157" Positon="152.102 331.697" />
      <Point id="11" Intensity="17.9922" Positon="158.413 197.335" />
      <Point id="12" Intensity="12.7726" Positon="353.825 126.734" />
      <Point id="13" Intensity="9.90588" Positon="114.369 229.446" />
      <Point id="14" Intensity="8.90588" Positon="99.2232 297.777" />
      <Point id="15" Intensity="7.69804" Positon="332.231 110.213" />
      <Point id="16" Intensity="4.54118" Positon="128.957 318.13" />
      <Point id="17" Intensity="2.87451" Positon="275.427 163.014" />
      <Point id="18" Intensity="1.98824" Positon="121 313" />
      <Point id="19" Intensity="1.73333" Positon="105 412" />
      <Point id="20" Intensity="1.58039" Positon="187 348" />
      <Point id="21" Intensity="1.52941" Positon="175 343" />
      <Point id="22" Intensity="1.37647" Positon="342 123" />
      <Point id="23" Intensity="1.37647" Positon="125 412" />
      <Point id="24" Intensity="1.22353" Positon="155 262" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_36">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="9" OriginalFrameIndex="36" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="230.843" SegmentationPoints="396.758 133.54 324.429 178.265 270.238 214.987 439.464 197.399 383.846 232.203 312.692 278.825" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="87.4196" Positon="59.452 259.168" />
      <Point id="1" Intensity="64.1216" Positon="124.055 344.47" />
      <Point id="2" Intensity="57.4354" Positon="133.865 321.551" />
      <Point id="3" Intensity="54.0196" Positon="439.464 197.399" />
      <Point id="4" Intensity="53.7843" Positon="383.846 232.203" />
      <Point id="5" Intensity="43.6628" Positon="312.692 278.825" />
      <Point id="6" Intensity="33.9647" Positon="270.883 185.275" />
      <Point id="7" Intensity="33.8" Positon="270.238 214.987" />
      <Point id="8" Intensity="33.5726" Positon="128.096 205.129" />
      <Point id="9" Intensity="23.4314" Positon="396.758 133.54" />
      <Point id="10" Intensity="22.1451" Positon="324.429 178.265" />
      <Point id="11" Intensity="20.3569" Positon="162.69 202.919" />
      <Point id="12" Intensity="8.61177" Positon="355.512 124.005" />
      <Point id="13" Intensity="5.42745" Positon="121.03 238.002" />
      <Point id="14" Intensity="5.34118" Positon="332.541 110.498" />
      <Point id="15" Intensity="3.04706" Positon="278.57 164.547" />
      <Point id="16" Intensity="2.29412" Positon="163.022 268.511" />
      <Point id="17" Intensity="2.12157" Positon="177.976 344.488" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_40">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="10" OriginalFrameIndex="40" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="213.027" SegmentationPoints="398.103 130.887 328.19 177.266 275.598 216.197 443.761 191.946 389.953 228.742 321.343 278.083" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="88.7451" Positon="58.7602 259.245" />
      <Point id="1" Intensity="77.5882" Positon="134.867 350.785" />
      <Point id="2" Intensity="53.3922" Positon="389.953 228.742" />
      <Point id="3" Intensity="51.8588" Positon="443.761 191.946" />
      <Point id="4" Intensity="46.9725" Positon="321.343 278.083" />
      <Point id="5" Intensity="35.4353" Positon="140.54 326.811" />
      <Point id="6" Intensity="33.7608" Positon="132.839 211.93" />
      <Point id="7" Intensity="33.2118" Positon="274.781 186.558" />
      <Point id="8" Intensity="29.0941" Positon="275.598 216.197" />
      <Point id="9" Intensity="19.0667" Positon="328.19 177.266" />
      <Point id="10" Intensity="18.4824" Positon="167.297 208.224" />
      <Point id="11" Intensity="12.6431" Positon="398.103 130.887" />
      <Point id="12" Intensity="7.69412" Positon="332.249 110.221" />
      <Point id="13" Intensity="6.76863" Positon="113.481 311.118" />
      <Point id="14" Intensity="6.75687" Positon="356.816 121.458" />
      <Point id="15" Intensity="5.90196" Positon="281.055 167.31" />
      <Point id="16" Intensity="2.90196" Positon="167.351 340.372" />
      <Point id="17" Intensity="1.83529" Positon="176 344" />
      <Point id="18" Intensity="1.68235" Positon="105 412" />
      <Point id="19" Intensity="1.37647" Positon="125 412" />
      <Point id="20" Intensity="1.27451" Positon="171 274" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_44">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="11" OriginalFrameIndex="44" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="210.722" SegmentationPoints="396.364 130.513 326.284 177.28 273.281 216.114 442.195 191.417 388.013 228.724 318.318 278.324" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="86.3529" Positon="58.8062 261.751" />
      <Point id="1" Intensity="59.1647" Positon="128.263 347.209" />
      <Point id="2" Intensity="56.2157" Positon="442.195 191.417" />
      <Point id="3" Intensity="54.1961" Positon="388.013 228.724" />
      <Point id="4" Intensity="40.7294" Positon="318.318 278.324" />
      <Point id="5" Intensity="35.2902" Positon="145.684 331.179" />
      <Point id="6" Intensity="30.2" Positon="273.281 216.114" />
      <Point id="7" Intensity="29.5137" Positon="274.33 187.51" />
      <Point id="8" Intensity="28.7725" Positon="129.609 212.734" />
      <Point id="9" Intensity="22.5216" Positon="165.275 207.934" />
      <Point id="10" Intensity="20.8902" Positon="326.284 177.28" />
      <Point id="11" Intensity="10.0353" Positon="111.123 311.14" />
      <Point id="12" Intensity="8.49019" Positon="396.364 130.513" />
      <Point id="13" Intensity="7.86275" Positon="280.565 166.534" />
      <Point id="14" Intensity="5.87059" Positon="354.423 120.856" />
      <Point id="15" Intensity="5.55686" Positon="332.624 110.465" />
      <Point id="16" Intensity="2.43529" Positon="175 345.609" />
      <Point id="17" Intensity="1.98824" Positon="169.462 274.461" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_48">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="12" OriginalFrameIndex="48" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="211.404" SegmentationPoints="392.641 139.705 318.595 179.82 261.958 213.768 432.016 205.2 374.845 236.882 300.165 279.893" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="76.2118" Positon="59.4757 261.561" />
      <Point id="1" Intensity="55.153" Positon="432.016 205.2" />
      <Point id="2" Intensity="49.4" Positon="374.845 236.882" />
      <Point id="3" Intensity="38.6196" Positon="105.165 331.339" />
      <Point id="4" Intensity="35.7922" Positon="300.165 279.893" />
      <Point id="5" Intensity="32.4196" Positon="261.958 213.768" />
      <Point id="6" Intensity="31.1725" Positon="120.194 197.235" />
      <Point id="7" Intensity="24.498" Positon="265.492 185.268" />
      <Point id="8" Intensity="21.2549" Positon="155.603 196.162" />
      <Point id="9" Intensity="19.8824" Positon="392.641 139.705" />
      <Point id="10" Intensity="18.7569" Positon="318.595 179.82" />
      <Point id="11" Intensity="14.2863" Positon="143.553 328.848" />
      <Point id="12" Intensity="13.1804" Positon="112.04 226.448" />
      <Point id="13" Intensity="11.4941" Positon="273.119 166.69" />
      <Point id="14" Intensity="9.83137" Positon="352.364 126.25" />
      <Point id="15" Intensity="7.67843" Positon="332.234 110.208" />
      <Point id="16" Intensity="4.25882" Positon="184.735 349.29" />
      <Point id="17" Intensity="3" Positon="152.502 261.988" />
      <Point id="18" Intensity="2.95686" Positon="107.163 306.765" />
      <Point id="19" Intensity="2.94902" Positon="98.9481 299.577" />
      <Point id="20" Intensity="2.70588" Positon="423.075 356.462" />
      <Point id="21" Intensity="2.03922" Positon="121 315" />
      <Point id="22" Intensity="1.95686" Positon="126.513 318.513" />
      <Point id="23" Intensity="1.73333" Positon="105 412" />
      <Point id="24" Intensity="1.32549" Positon="125 412" />
      <Point id="25" Intensity="1.17255" Positon="166 341" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_52">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="13" OriginalFrameIndex="52" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="222.173" SegmentationPoints="390.334 145.026 314.343 181.077 256.083 211.973 426 212.244 367.143 240.934 290.23 279.921" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="66.0667" Positon="58.9275 260.504" />
      <Point id="1" Intensity="55.4628" Positon="426 212.244" />
      <Point id="2" Intensity="50.1765" Positon="367.143 240.934" />
      <Point id="3" Intensity="38.3882" Positon="290.23 279.921" />
      <Point id="4" Intensity="30.4549" Positon="256.083 211.973" />
      <Point id="5" Intensity="28.4588" Positon="390.334 145.026" />
      <Point id="6" Intensity="28.2863" Positon="95.0967 321.973" />
      <Point id="7" Intensity="26.7686" Positon="115.455 188.766" />
      <Point id="8" Intensity="24.0745" Positon="260.156 183.557" />
      <Point id="9" Intensity="20.0941" Positon="151.24 189.911" />
      <Point id="10" Intensity="19.2314" Positon="314.343 181.077" />
      <Point id="11" Intensity="16.0235" Positon="105.37 217.751" />
      <Point id="12" Intensity="14.8431" Positon="269.822 164.452" />
      <Point id="13" Intensity="11.8431" Positon="350.558 129.331" />
      <Point id="14" Intensity="7.76471" Positon="332.242 110.212" />
      <Point id="15" Intensity="5.52941" Positon="144.788 329.438" />
      <Point id="16" Intensity="3.91765" Positon="155.11 335.055" />
      <Point id="17" Intensity="3.77255" Positon="133.284 322.311" />
      <Point id="18" Intensity="3.6549" Positon="143.584 254.187" />
      <Point id="19" Intensity="3.43137" Positon="411.025 361.988" />
      <Point id="20" Intensity="2.39608" Positon="65 272" />
      <Point id="21" Intensity="1.73333" Positon="105 412" />
      <Point id="22" Intensity="1.37647" Positon="125 412" />
      <Point id="23" Intensity="1.22353" Positon="176 346" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_56">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="14" OriginalFrameIndex="56" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="134.992" SegmentationPoints="386.392 152.001 307.349 182.798 247.814 209.241 417.31 221.634 356.337 246.067 276.799 279.688" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="45.1216" Positon="59.0898 273.711" />
      <Point id="1" Intensity="37.2981" Positon="81.0387 310.569" />
      <Point id="2" Intensity="34.7608" Positon="417.31 221.634" />
      <Point id="3" Intensity="32.4314" Positon="58.2846 259.714" />
      <Point id="4" Intensity="27.4667" Positon="356.337 246.067" />
      <Point id="5" Intensity="21.4745" Positon="386.392 152.001" />
      <Point id="6" Intensity="21.3373" Positon="247.814 209.241" />
      <Point id="7" Intensity="20.9412" Positon="254.095 180.788" />
      <Point id="8" Intensity="16.8863" Positon="276.799 279.688" />
      <Point id="9" Intensity="13.0667" Positon="307.349 182.798" />
      <Point id="10" Intensity="12.9647" Positon="109.926 176.839" />
      <Point id="11" Intensity="12.0627" Positon="95.2783 203.696" />
      <Point id="12" Intensity="11.1765" Positon="153.993 334.526" />
      <Point id="13" Intensity="9.2549" Positon="145.385 180.826" />
      <Point id="14" Intensity="7.70196" Positon="348.048 133.867" />
      <Point id="15" Intensity="5.54118" Positon="332.68 110.507" />
      <Point id="16" Intensity="4.38039" Positon="136.206 324.015" />
      <Point id="17" Intensity="1.93726" Positon="124.658 316.105" />
      <Point id="18" Intensity="1.32549" Positon="389 371" />
      <Point id="19" Intensity="1.12157" Positon="105 412" />
      <Point id="20" Intensity="0.917647" Positon="138 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_60">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="15" OriginalFrameIndex="60" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="213.141" SegmentationPoints="384.177 156.477 304.192 183.779 242.943 207.69 411.563 227.529 350.281 248.922 268.615 279.069" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="55.1883" Positon="411.563 227.529" />
      <Point id="1" Intensity="43.5137" Positon="350.281 248.922" />
      <Point id="2" Intensity="40.4981" Positon="59.1368 277.938" />
      <Point id="3" Intensity="34.8941" Positon="268.615 279.069" />
      <Point id="4" Intensity="33.1098" Positon="73.6098 304.146" />
      <Point id="5" Intensity="30.7294" Positon="242.943 207.69" />
      <Point id="6" Intensity="28.3255" Positon="384.177 156.477" />
      <Point id="7" Intensity="22.9686" Positon="107.219 169.401" />
      <Point id="8" Intensity="22.8941" Positon="250.481 179.445" />
      <Point id="9" Intensity="20.4902" Positon="304.192 183.779" />
      <Point id="10" Intensity="19.4784" Positon="344.9 135.839" />
      <Point id="11" Intensity="18.5882" Positon="91.4015 195.625" />
      <Point id="12" Intensity="14.8941" Positon="142.213 174.485" />
      <Point id="13" Intensity="14.349" Positon="261.628 162.963" />
      <Point id="14" Intensity="5.58431" Positon="332.61 110.473" />
      <Point id="15" Intensity="5.15294" Positon="126.237 237.458" />
      <Point id="16" Intensity="3.78824" Positon="377.074 374.975" />
      <Point id="17" Intensity="2.81569" Positon="60.1964 258.778" />
      <Point id="18" Intensity="2.52157" Positon="184.288 373.429" />
      <Point id="19" Intensity="2.12157" Positon="155.024 335.512" />
      <Point id="20" Intensity="1.81569" Positon="72.486 276.486" />
      <Point id="21" Intensity="1.58039" Positon="136 324" />
      <Point id="22" Intensity="1.22353" Positon="126 317" />
      <Point id="23" Intensity="1.17255" Positon="146 330" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_64">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="16" OriginalFrameIndex="64" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="211.62" SegmentationPoints="380.515 161.917 299.288 184.454 236.54 204.983 403.866 234.188 341.239 252.197 258.324 277.707" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="54.1647" Positon="403.866 234.188" />
      <Point id="1" Intensity="43.698" Positon="64.457 294.756" />
      <Point id="2" Intensity="41.3725" Positon="341.239 252.197" />
      <Point id="3" Intensity="40.2157" Positon="258.324 277.707" />
      <Point id="4" Intensity="38.0471" Positon="86.9765 187.549" />
      <Point id="5" Intensity="30.3569" Positon="236.54 204.983" />
      <Point id="6" Intensity="29.4118" Positon="245.898 176.82" />
      <Point id="7" Intensity="27.5922" Positon="380.515 161.917" />
      <Point id="8" Intensity="21.9804" Positon="103.62 159.663" />
      <Point id="9" Intensity="21.6392" Positon="342.453 139.287" />
      <Point id="10" Intensity="17.9176" Positon="299.288 184.454" />
      <Point id="11" Intensity="14.102" Positon="258.538 160.183" />
      <Point id="12" Intensity="9.54902" Positon="138.232 166.615" />
      <Point id="13" Intensity="5.54118" Positon="332.599 110.487" />
      <Point id="14" Intensity="4.85882" Positon="166.326 366.401" />
      <Point id="15" Intensity="4.76471" Positon="359.688 379.97" />
      <Point id="16" Intensity="3.56471" Positon="144.441 329.535" />
      <Point id="17" Intensity="3.45098" Positon="119.095 228.395" />
      <Point id="18" Intensity="2.38824" Positon="367.985 147" />
      <Point id="19" Intensity="1.55294" Positon="460.5 290" />
      <Point id="20" Intensity="1.22353" Positon="136 324" />
      <Point id="21" Intensity="1.12157" Positon="105 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_68">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="17" OriginalFrameIndex="68" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="123.275" SegmentationPoints="376.551 166.851 293.297 184.925 229.812 201.113 394.904 240.906 330.815 254.931 247.448 275.285" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="32.3843" Positon="241.218 173.781" />
      <Point id="1" Intensity="32.2706" Positon="81.9875 176.124" />
      <Point id="2" Intensity="28.2039" Positon="394.904 240.906" />
      <Point id="3" Intensity="21.5177" Positon="330.815 254.931" />
      <Point id="4" Intensity="21.149" Positon="376.551 166.851" />
      <Point id="5" Intensity="19.9686" Positon="229.812 201.113" />
      <Point id="6" Intensity="19.4118" Positon="247.448 275.285" />
      <Point id="7" Intensity="13.0235" Positon="293.297 184.925" />
      <Point id="8" Intensity="12.1294" Positon="341.298 143.891" />
      <Point id="9" Intensity="5.6549" Positon="332.623 110.466" />
      <Point id="10" Intensity="4.19608" Positon="135.022 158.063" />
      <Point id="11" Intensity="2.82353" Positon="148.75 358.2" />
      <Point id="12" Intensity="2.75294" Positon="100.474 207.449" />
      <Point id="13" Intensity="2.45098" Positon="101.808 149.779" />
      <Point id="14" Intensity="1.78824" Positon="450.875 297" />
      <Point id="15" Intensity="1.41176" Positon="253.5 160.5" />
      <Point id="16" Intensity="1.17255" Positon="342 384" />
      <Point id="17" Intensity="1.07059" Positon="105 412" />
      <Point id="18" Intensity="0.968627" Positon="332 139" />
      <Point id="19" Intensity="0.917647" Positon="138 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_72">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="18" OriginalFrameIndex="72" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="224.867" SegmentationPoints="373.769 170.743 289.791 184.995 225.614 199.016 388.743 245.347 324.207 256.815 239.973 273.526" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="52.851" Positon="388.743 245.347" />
      <Point id="1" Intensity="52.047" Positon="79.2979 168.37" />
      <Point id="2" Intensity="46.8" Positon="239.973 273.526" />
      <Point id="3" Intensity="45.2118" Positon="324.207 256.815" />
      <Point id="4" Intensity="34.3059" Positon="237.904 171.63" />
      <Point id="5" Intensity="29.5255" Positon="225.614 199.016" />
      <Point id="6" Intensity="28.8627" Positon="373.769 170.743" />
      <Point id="7" Intensity="22.6118" Positon="337.066 144.695" />
      <Point id="8" Intensity="21.6157" Positon="289.791 184.995" />
      <Point id="9" Intensity="11.9726" Positon="138.019 352.692" />
      <Point id="10" Intensity="11.9647" Positon="251.556 158.02" />
      <Point id="11" Intensity="7.66275" Positon="332.256 110.217" />
      <Point id="12" Intensity="5.01961" Positon="133.139 152.332" />
      <Point id="13" Intensity="3.46275" Positon="329.324 386" />
      <Point id="14" Intensity="3.16863" Positon="107.49 211.968" />
      <Point id="15" Intensity="3.10588" Positon="94.7197 196.788" />
      <Point id="16" Intensity="1.7451" Positon="443.485 306.515" />
      <Point id="17" Intensity="1.68235" Positon="105 412" />
      <Point id="18" Intensity="1.62353" Positon="97.5 204.5" />
      <Point id="19" Intensity="1.32549" Positon="362 155" />
      <Point id="20" Intensity="1.32549" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_76">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="19" OriginalFrameIndex="76" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="226.804" SegmentationPoints="369.87 175.298 285.15 185.106 220.447 195.586 381.365 250.126 315.395 258.641 231.074 271.003" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="51.8157" Positon="381.365 250.126" />
      <Point id="1" Intensity="49.8431" Positon="231.074 271.003" />
      <Point id="2" Intensity="45.1059" Positon="315.395 258.641" />
      <Point id="3" Intensity="38.4902" Positon="76.7195 160.343" />
      <Point id="4" Intensity="32.4196" Positon="234.545 168.968" />
      <Point id="5" Intensity="31.0667" Positon="220.447 195.586" />
      <Point id="6" Intensity="29.251" Positon="369.87 175.298" />
      <Point id="7" Intensity="21.6824" Positon="335.221 147.757" />
      <Point id="8" Intensity="19.7216" Positon="285.15 185.106" />
      <Point id="9" Intensity="9.77647" Positon="249.817 154.63" />
      <Point id="10" Intensity="9.37255" Positon="91.682 192.858" />
      <Point id="11" Intensity="8.78823" Positon="124.201 344.533" />
      <Point id="12" Intensity="5.81961" Positon="312.951 388" />
      <Point id="13" Intensity="5.58824" Positon="332.612 110.474" />
      <Point id="14" Intensity="3.83922" Positon="430.183 312.948" />
      <Point id="15" Intensity="3.15294" Positon="102.387 203.454" />
      <Point id="16" Intensity="1.22353" Positon="359 159" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_80">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="20" OriginalFrameIndex="80" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="229.361" SegmentationPoints="366.039 180.327 280.904 185.107 215.748 191.873 372.914 255.675 306.518 260.356 221.397 267.654" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="52.4078" Positon="221.397 267.654" />
      <Point id="1" Intensity="49.9451" Positon="372.914 255.675" />
      <Point id="2" Intensity="41.251" Positon="306.518 260.356" />
      <Point id="3" Intensity="34.9333" Positon="230.704 165.341" />
      <Point id="4" Intensity="33.3843" Positon="366.039 180.327" />
      <Point id="5" Intensity="31.502" Positon="215.748 191.873" />
      <Point id="6" Intensity="20.8706" Positon="280.904 185.107" />
      <Point id="7" Intensity="19.6235" Positon="333.307 151.853" />
      <Point id="8" Intensity="13.1804" Positon="85.3216 181.638" />
      <Point id="9" Intensity="7.75294" Positon="332.245 110.218" />
      <Point id="10" Intensity="4.69412" Positon="111.739 335.536" />
      <Point id="11" Intensity="2.37647" Positon="97.5643 193.129" />
      <Point id="12" Intensity="2.29804" Positon="417.082 320.565" />
      <Point id="13" Intensity="2.08627" Positon="248.259 150.293" />
      <Point id="14" Intensity="1.88627" Positon="295.486 389" />
      <Point id="15" Intensity="1.68235" Positon="105 412" />
      <Point id="16" Intensity="1.37647" Positon="244 156" />
      <Point id="17" Intensity="1.32549" Positon="125 412" />
      <Point id="18" Intensity="1.22353" Positon="356 164" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_84">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="21" OriginalFrameIndex="84" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="224.043" SegmentationPoints="360.513 184.523 275.408 183.93 209.584 186.181 363.021 259.945 295.223 260.72 210.083 262.364" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="56.6627" Positon="210.083 262.364" />
      <Point id="1" Intensity="46.8392" Positon="363.021 259.945" />
      <Point id="2" Intensity="40.8549" Positon="295.223 260.72" />
      <Point id="3" Intensity="33.6" Positon="209.584 186.181" />
      <Point id="4" Intensity="31.1216" Positon="226.845 161.198" />
      <Point id="5" Intensity="29.3765" Positon="360.513 184.523" />
      <Point id="6" Intensity="16.9333" Positon="79.4752 167.997" />
      <Point id="7" Intensity="16.7098" Positon="275.408 183.93" />
      <Point id="8" Intensity="15.6824" Positon="329.671 154.926" />
      <Point id="9" Intensity="7.79216" Positon="478.647 318.997" />
      <Point id="10" Intensity="7.78431" Positon="332.239 110.22" />
      <Point id="11" Intensity="2.70196" Positon="97.8302 324.415" />
      <Point id="12" Intensity="2.39608" Positon="276 389" />
      <Point id="13" Intensity="1.68235" Positon="105 412" />
      <Point id="14" Intensity="1.42745" Positon="322 148" />
      <Point id="15" Intensity="1.37647" Positon="92 181" />
      <Point id="16" Intensity="1.37647" Positon="125 412" />
      <Point id="17" Intensity="1.27451" Positon="239 153" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_88">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="22" OriginalFrameIndex="88" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="205.6" SegmentationPoints="353.382 191.283 268.413 183.606 202.527 180.237 348.68 266.908 280.902 261.876 195.808 255.918" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="52.9686" Positon="195.808 255.918" />
      <Point id="1" Intensity="41.898" Positon="348.68 266.908" />
      <Point id="2" Intensity="34.6588" Positon="280.902 261.876" />
      <Point id="3" Intensity="31.8235" Positon="202.527 180.237" />
      <Point id="4" Intensity="30.8432" Positon="353.382 191.283" />
      <Point id="5" Intensity="28.0392" Positon="221.192 156.138" />
      <Point id="6" Intensity="20.1098" Positon="324.835 158.991" />
      <Point id="7" Intensity="13.4078" Positon="268.413 183.606" />
      <Point id="8" Intensity="7.81961" Positon="332.184 110.223" />
      <Point id="9" Intensity="7.77647" Positon="75.5598 156.796" />
      <Point id="10" Intensity="5.72941" Positon="249.861 387.77" />
      <Point id="11" Intensity="5.64706" Positon="237.858 145.872" />
      <Point id="12" Intensity="5.57255" Positon="449.467 319.3" />
      <Point id="13" Intensity="3.50588" Positon="489.82 285.724" />
      <Point id="14" Intensity="1.78824" Positon="125 412.414" />
      <Point id="15" Intensity="1.68235" Positon="105 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_92">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="23" OriginalFrameIndex="92" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="44.6314" SegmentationPoints="344.22 196.668 260.588 181.57 195.497 172.61 331.97 271.991 266.405 260.413 181.727 247.119" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="11.4745" Positon="181.727 247.119" />
      <Point id="1" Intensity="9.75686" Positon="195.497 172.61" />
      <Point id="2" Intensity="9.08235" Positon="344.22 196.668" />
      <Point id="3" Intensity="8.55294" Positon="332.223 110.331" />
      <Point id="4" Intensity="7.85882" Positon="217.721 152.064" />
      <Point id="5" Intensity="7.27451" Positon="260.588 181.57" />
      <Point id="6" Intensity="4.06275" Positon="331.97 271.991" />
      <Point id="7" Intensity="3.32549" Positon="319.969 162.844" />
      <Point id="8" Intensity="2.98039" Positon="266.405 260.413" />
      <Point id="9" Intensity="2.96471" Positon="486.014 311.517" />
      <Point id="10" Intensity="1.80784" Positon="125 412.429" />
      <Point id="11" Intensity="1.80392" Positon="72.0217 412.478" />
      <Point id="12" Intensity="1.73333" Positon="105 412" />
      <Point id="13" Intensity="1.27059" Positon="64 412.5" />
      <Point id="14" Intensity="1.0902" Positon="137.906 412" />
      <Point id="15" Intensity="0.705882" Positon="119 412.5" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_96">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="24" OriginalFrameIndex="96" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="221.447" SegmentationPoints="334.346 203.034 252.469 179.439 188.505 164.304 313.245 276.558 250.154 258.722 166.547 236.695" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="68.5255" Positon="480.077 314.44" />
      <Point id="1" Intensity="55.9412" Positon="166.547 236.695" />
      <Point id="2" Intensity="41.9843" Positon="250.154 258.722" />
      <Point id="3" Intensity="41.6274" Positon="313.245 276.558" />
      <Point id="4" Intensity="32.1176" Positon="334.346 203.034" />
      <Point id="5" Intensity="32.1137" Positon="311.985 166.359" />
      <Point id="6" Intensity="31.6353" Positon="188.505 164.304" />
      <Point id="7" Intensity="26.5961" Positon="210.409 144.583" />
      <Point id="8" Intensity="18.1412" Positon="252.469 179.439" />
      <Point id="9" Intensity="14.4235" Positon="194.941 376.578" />
      <Point id="10" Intensity="14.0706" Positon="429.797 146.728" />
      <Point id="11" Intensity="10.4902" Positon="404.108 347.09" />
      <Point id="12" Intensity="7.74902" Positon="332.243 110.218" />
      <Point id="13" Intensity="2.74118" Positon="454.777 336.223" />
      <Point id="14" Intensity="1.68235" Positon="105 412" />
      <Point id="15" Intensity="1.37647" Positon="125 412" />
      <Point id="16" Intensity="1.27451" Positon="233 135" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_100">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="25" OriginalFrameIndex="100" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="222.604" SegmentationPoints="330.643 204.913 249.631 178.746 186.327 161.478 307.03 277.768 244.392 257.71 162.364 233.49" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="63.749" Positon="472.875 320.767" />
      <Point id="1" Intensity="56.7804" Positon="162.364 233.49" />
      <Point id="2" Intensity="41.3608" Positon="244.392 257.71" />
      <Point id="3" Intensity="38.9961" Positon="307.03 277.768" />
      <Point id="4" Intensity="34.8" Positon="186.327 161.478" />
      <Point id="5" Intensity="34.7294" Positon="309.333 167.077" />
      <Point id="6" Intensity="31.6784" Positon="429.272 150.094" />
      <Point id="7" Intensity="30.3255" Positon="330.643 204.913" />
      <Point id="8" Intensity="28.5726" Positon="208.828 142.161" />
      <Point id="9" Intensity="20.3412" Positon="249.631 178.746" />
      <Point id="10" Intensity="12.4588" Positon="186.34 373.933" />
      <Point id="11" Intensity="10.8118" Positon="396.511 350.668" />
      <Point id="12" Intensity="6.31765" Positon="442.262 331.532" />
      <Point id="13" Intensity="5.59216" Positon="332.587 110.474" />
      <Point id="14" Intensity="1.22353" Positon="474 267" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_104">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="26" OriginalFrameIndex="104" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="162.529" SegmentationPoints="324.449 207.074 244.606 176.074 183.171 155.782 296.013 278.657 235.428 254.982 154.538 225.782" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="57.5177" Positon="461.473 330.629" />
      <Point id="1" Intensity="47.7961" Positon="154.538 225.782" />
      <Point id="2" Intensity="33.0157" Positon="235.428 254.982" />
      <Point id="3" Intensity="26.4471" Positon="305.181 169.624" />
      <Point id="4" Intensity="25.8667" Positon="296.013 278.657" />
      <Point id="5" Intensity="23.4118" Positon="207.354 138.043" />
      <Point id="6" Intensity="22.6902" Positon="183.171 155.782" />
      <Point id="7" Intensity="20.6824" Positon="324.449 207.074" />
      <Point id="8" Intensity="14.1843" Positon="426.086 157.992" />
      <Point id="9" Intensity="12.4784" Positon="244.606 176.074" />
      <Point id="10" Intensity="12.1765" Positon="169.193 367.575" />
      <Point id="11" Intensity="7.78432" Positon="332.223 110.204" />
      <Point id="12" Intensity="5.36471" Positon="431.468 346.958" />
      <Point id="13" Intensity="1.94902" Positon="426.435 353" />
      <Point id="14" Intensity="1.73333" Positon="105 412" />
      <Point id="15" Intensity="1.37647" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_108">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="27" OriginalFrameIndex="108" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="208.522" SegmentationPoints="317.848 209.711 240.616 174.304 179.949 150.522 285.884 279.342 226.543 252.488 148.109 219.502" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="73.5294" Positon="448.545 339.47" />
      <Point id="1" Intensity="57.4863" Positon="148.109 219.502" />
      <Point id="2" Intensity="45.6079" Positon="226.543 252.488" />
      <Point id="3" Intensity="33.0039" Positon="285.884 279.342" />
      <Point id="4" Intensity="29.4824" Positon="301.482 171.349" />
      <Point id="5" Intensity="29.349" Positon="423.011 165.684" />
      <Point id="6" Intensity="28.051" Positon="317.848 209.711" />
      <Point id="7" Intensity="23.6079" Positon="205.149 134.669" />
      <Point id="8" Intensity="22.4353" Positon="179.949 150.522" />
      <Point id="9" Intensity="21.9373" Positon="240.616 174.304" />
      <Point id="10" Intensity="17.5451" Positon="154.283 361.238" />
      <Point id="11" Intensity="10.6157" Positon="367.036 361.61" />
      <Point id="12" Intensity="5.47059" Positon="332.585 110.467" />
      <Point id="13" Intensity="1.76471" Positon="467 277.5" />
      <Point id="14" Intensity="1.68235" Positon="476 267" />
      <Point id="15" Intensity="1.27451" Positon="297 162" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_112">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="28" OriginalFrameIndex="112" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="221.592" SegmentationPoints="313.958 211.133 238.123 173.145 178.16 146.864 279.565 279.495 221.015 250.603 143.982 215.113" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="66.7882" Positon="441.177 344.516" />
      <Point id="1" Intensity="60.0157" Positon="143.982 215.113" />
      <Point id="2" Intensity="46.2471" Positon="221.015 250.603" />
      <Point id="3" Intensity="40" Positon="279.565 279.495" />
      <Point id="4" Intensity="30.8902" Positon="420.899 170.127" />
      <Point id="5" Intensity="28.4392" Positon="313.958 211.133" />
      <Point id="6" Intensity="28.4118" Positon="298.42 171.396" />
      <Point id="7" Intensity="26.0157" Positon="178.16 146.864" />
      <Point id="8" Intensity="23.4157" Positon="204.26 132.632" />
      <Point id="9" Intensity="20.8745" Positon="238.123 173.145" />
      <Point id="10" Intensity="15.2157" Positon="144.918 356.822" />
      <Point id="11" Intensity="12.7765" Positon="356.276 364.849" />
      <Point id="12" Intensity="5.52157" Positon="466.637 277.514" />
      <Point id="13" Intensity="4.0902" Positon="333.114 111.027" />
      <Point id="14" Intensity="1.37647" Positon="419 311" />
      <Point id="15" Intensity="1.32549" Positon="414 314" />
      <Point id="16" Intensity="1.27451" Positon="409 317" />
      <Point id="17" Intensity="1.27451" Positon="409 354" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_116">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="29" OriginalFrameIndex="116" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="214.075" SegmentationPoints="310.987 212.116 236.066 172.204 176.869 144.383 274.889 279.681 217.102 249.347 141.324 212.28" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="56.4471" Positon="141.324 212.28" />
      <Point id="1" Intensity="55.2235" Positon="435.586 348.027" />
      <Point id="2" Intensity="47.1804" Positon="217.102 249.347" />
      <Point id="3" Intensity="37.2745" Positon="274.889 279.681" />
      <Point id="4" Intensity="33.5137" Positon="419.449 173.271" />
      <Point id="5" Intensity="28.7373" Positon="310.987 212.116" />
      <Point id="6" Intensity="27.6039" Positon="296.143 171.483" />
      <Point id="7" Intensity="25.6" Positon="176.869 144.383" />
      <Point id="8" Intensity="23.3451" Positon="203.083 130.747" />
      <Point id="9" Intensity="18.8353" Positon="236.066 172.204" />
      <Point id="10" Intensity="11.2824" Positon="462.114 282.092" />
      <Point id="11" Intensity="10.6784" Positon="138.661 353.659" />
      <Point id="12" Intensity="7.77647" Positon="348.665 366.715" />
      <Point id="13" Intensity="7.25882" Positon="332.341 110.017" />
      <Point id="14" Intensity="6.04314" Positon="422.826 308.699" />
      <Point id="15" Intensity="1.73333" Positon="105 412" />
      <Point id="16" Intensity="1.32549" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_120">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="30" OriginalFrameIndex="120" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="212.282" SegmentationPoints="303.235 214.098 232.188 169.599 174.387 138.314 263.017 279.038 207.172 245.172 134.001 203.219" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="65.7961" Positon="415.588 358.406" />
      <Point id="1" Intensity="57.7451" Positon="134.001 203.219" />
      <Point id="2" Intensity="49.9883" Positon="207.172 245.172" />
      <Point id="3" Intensity="39.2824" Positon="263.017 279.038" />
      <Point id="4" Intensity="32.3922" Positon="415.654 182.115" />
      <Point id="5" Intensity="29.4275" Positon="303.235 214.098" />
      <Point id="6" Intensity="18.9922" Positon="292.174 174.136" />
      <Point id="7" Intensity="18.3961" Positon="174.387 138.314" />
      <Point id="8" Intensity="17.4431" Positon="232.188 169.599" />
      <Point id="9" Intensity="17.2275" Positon="201.752 126.771" />
      <Point id="10" Intensity="14.5451" Positon="417.881 312.42" />
      <Point id="11" Intensity="11.9373" Positon="383.613 365.618" />
      <Point id="12" Intensity="11.3137" Positon="444.458 295.874" />
      <Point id="13" Intensity="11.2157" Positon="330.316 371.372" />
      <Point id="14" Intensity="7.83921" Positon="121.268 343.857" />
      <Point id="15" Intensity="5.24706" Positon="332.509 110.465" />
      <Point id="16" Intensity="2.81961" Positon="402.403 320.979" />
      <Point id="17" Intensity="1.27451" Positon="434 302" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_124">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="31" OriginalFrameIndex="124" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="144.592" SegmentationPoints="303.611 215.707 232.29 170.383 175.542 139.087 263.659 280.477 208.129 246.378 135.16 204.486" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="45.8157" Positon="417.288 357.713" />
      <Point id="1" Intensity="37.6902" Positon="135.16 204.486" />
      <Point id="2" Intensity="37.5333" Positon="208.129 246.378" />
      <Point id="3" Intensity="24.2196" Positon="417.668 185.189" />
      <Point id="4" Intensity="24.0863" Positon="291.34 175.339" />
      <Point id="5" Intensity="22.7451" Positon="263.659 280.477" />
      <Point id="6" Intensity="16.9177" Positon="303.611 215.707" />
      <Point id="7" Intensity="16.1059" Positon="232.29 170.383" />
      <Point id="8" Intensity="13.6" Positon="175.542 139.087" />
      <Point id="9" Intensity="13.3804" Positon="420.952 312.868" />
      <Point id="10" Intensity="11.4902" Positon="202.474 126.457" />
      <Point id="11" Intensity="11.0353" Positon="446.239 296.867" />
      <Point id="12" Intensity="7.13726" Positon="332.336 110.018" />
      <Point id="13" Intensity="4.39216" Positon="330.633 372.772" />
      <Point id="14" Intensity="2.96471" Positon="381.929 371.5" />
      <Point id="15" Intensity="1.68235" Positon="105 412" />
      <Point id="16" Intensity="1.47843" Positon="407 320" />
      <Point id="17" Intensity="1.37647" Positon="435 304" />
      <Point id="18" Intensity="1.32549" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_128">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="32" OriginalFrameIndex="128" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="208.314" SegmentationPoints="307.384 215.11 234.465 172.098 176.792 142.522 268.685 281.024 212.633 248.67 138.744 209.154" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="53.1647" Positon="138.744 209.154" />
      <Point id="1" Intensity="48.0117" Positon="212.633 248.67" />
      <Point id="2" Intensity="40.4392" Positon="428.839 351.748" />
      <Point id="3" Intensity="36.6275" Positon="420.092 182.058" />
      <Point id="4" Intensity="34.1726" Positon="268.685 281.024" />
      <Point id="5" Intensity="32.1059" Positon="294.134 174.748" />
      <Point id="6" Intensity="27.6078" Positon="307.384 215.11" />
      <Point id="7" Intensity="24.3059" Positon="176.792 142.522" />
      <Point id="8" Intensity="21.051" Positon="234.465 172.098" />
      <Point id="9" Intensity="20.0941" Positon="202.792 128.175" />
      <Point id="10" Intensity="10.102" Positon="340.345 370.826" />
      <Point id="11" Intensity="9.16863" Positon="419.089 314.074" />
      <Point id="12" Intensity="6.35294" Positon="446.365 296.412" />
      <Point id="13" Intensity="5.8902" Positon="409.812 361.166" />
      <Point id="14" Intensity="5.46667" Positon="459.29 287.998" />
      <Point id="15" Intensity="4.15686" Positon="333.121 111.008" />
      <Point id="16" Intensity="3.8" Positon="388.652 369.894" />
      <Point id="17" Intensity="1.83529" Positon="129 349" />
      <Point id="18" Intensity="1.52941" Positon="428 308" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_132">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="33" OriginalFrameIndex="132" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="199.82" SegmentationPoints="317.234 212.399 240.718 175.449 180.897 151.227 283.898 281.301 225.49 253.558 147.867 219.605" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="62.2745" Positon="447.218 340.435" />
      <Point id="1" Intensity="56.2824" Positon="147.867 219.605" />
      <Point id="2" Intensity="45.098" Positon="225.49 253.558" />
      <Point id="3" Intensity="33.9765" Positon="300.698 173.226" />
      <Point id="4" Intensity="33.4078" Positon="426.238 170.299" />
      <Point id="5" Intensity="29.3569" Positon="283.898 281.301" />
      <Point id="6" Intensity="26.6" Positon="205.662 133.429" />
      <Point id="7" Intensity="24.7294" Positon="317.234 212.399" />
      <Point id="8" Intensity="22.9843" Positon="180.897 151.227" />
      <Point id="9" Intensity="21.3686" Positon="240.718 175.449" />
      <Point id="10" Intensity="18.3137" Positon="413.234 356.498" />
      <Point id="11" Intensity="7.28627" Positon="363.045 364.734" />
      <Point id="12" Intensity="5.41569" Positon="332.527 110.487" />
      <Point id="13" Intensity="3.61177" Positon="151.297 360.517" />
      <Point id="14" Intensity="3.26275" Positon="467.22 280.328" />
      <Point id="15" Intensity="2.40392" Positon="293.511 157.532" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_136">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="34" OriginalFrameIndex="136" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="173.635" SegmentationPoints="321.42 210.893 243.316 176.732 182.861 154.48 290.575 281.099 230.804 255.282 152.203 223.948" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="49.953" Positon="456.023 334.2" />
      <Point id="1" Intensity="46.5451" Positon="152.203 223.948" />
      <Point id="2" Intensity="34.0863" Positon="303.164 172.737" />
      <Point id="3" Intensity="33.4039" Positon="230.804 255.282" />
      <Point id="4" Intensity="29.302" Positon="290.575 281.099" />
      <Point id="5" Intensity="24.3922" Positon="321.42 210.893" />
      <Point id="6" Intensity="23.6667" Positon="182.861 154.48" />
      <Point id="7" Intensity="22.2157" Positon="422.651 351.722" />
      <Point id="8" Intensity="20.4549" Positon="428.208 165.579" />
      <Point id="9" Intensity="18.0392" Positon="206.826 135.777" />
      <Point id="10" Intensity="16.3255" Positon="243.316 176.732" />
      <Point id="11" Intensity="7.70981" Positon="332.251 110.203" />
      <Point id="12" Intensity="5.80392" Positon="478.833 267.469" />
      <Point id="13" Intensity="3.6353" Positon="372.202 361.777" />
      <Point id="14" Intensity="1.78431" Positon="105 412" />
      <Point id="15" Intensity="1.58039" Positon="466 279" />
      <Point id="16" Intensity="1.52941" Positon="159 364" />
      <Point id="17" Intensity="1.32549" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_140">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="35" OriginalFrameIndex="140" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="218.847" SegmentationPoints="325.557 209.38 246.922 178.402 185.023 158.268 297.856 280.622 237.34 257.172 156.744 228.489" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="56.5922" Positon="156.744 228.489" />
      <Point id="1" Intensity="44.5647" Positon="237.34 257.172" />
      <Point id="2" Intensity="42.251" Positon="465.901 326.697" />
      <Point id="3" Intensity="37.953" Positon="305.835 170.39" />
      <Point id="4" Intensity="36.3647" Positon="297.856 280.622" />
      <Point id="5" Intensity="33.2353" Positon="185.023 158.268" />
      <Point id="6" Intensity="29.6392" Positon="208.43 138.374" />
      <Point id="7" Intensity="28.8353" Positon="325.557 209.38" />
      <Point id="8" Intensity="28.6902" Positon="430.232 160.454" />
      <Point id="9" Intensity="19.2549" Positon="246.922 178.402" />
      <Point id="10" Intensity="7.65882" Positon="332.254 110.217" />
      <Point id="11" Intensity="2.94902" Positon="175.515 370.62" />
      <Point id="12" Intensity="2.17647" Positon="383.953 357.627" />
      <Point id="13" Intensity="1.81569" Positon="436.514 343.486" />
      <Point id="14" Intensity="1.68235" Positon="105 412" />
      <Point id="15" Intensity="1.37647" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_144">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="36" OriginalFrameIndex="144" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="218.486" SegmentationPoints="332.184 206.831 251.397 180.459 188.306 163.608 308.857 279.589 246.726 259.783 164.446 235.667" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="55.8274" Positon="164.446 235.667" />
      <Point id="1" Intensity="45.4431" Positon="475.053 318.49" />
      <Point id="2" Intensity="41.851" Positon="246.726 259.783" />
      <Point id="3" Intensity="38.702" Positon="310.555 169.479" />
      <Point id="4" Intensity="36.8392" Positon="308.857 279.589" />
      <Point id="5" Intensity="31.9647" Positon="332.184 206.831" />
      <Point id="6" Intensity="31.3098" Positon="188.306 163.608" />
      <Point id="7" Intensity="29.1294" Positon="433.293 152.079" />
      <Point id="8" Intensity="27.6941" Positon="210.593 142.374" />
      <Point id="9" Intensity="20.6941" Positon="251.397 180.459" />
      <Point id="10" Intensity="13.3059" Positon="397.924 352.572" />
      <Point id="11" Intensity="7.70196" Positon="332.241 110.196" />
      <Point id="12" Intensity="6.76863" Positon="449.855 336.088" />
      <Point id="13" Intensity="1.68235" Positon="105 412" />
      <Point id="14" Intensity="1.37647" Positon="125 412" />
      <Point id="15" Intensity="1.22353" Positon="188 375" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_148">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="37" OriginalFrameIndex="148" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="97.0039" SegmentationPoints="339.215 203.02 257.571 182.412 193.528 170.028 321.898 276.995 258.322 261.595 175.041 243.54" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="38.9843" Positon="490.885 304.315" />
      <Point id="1" Intensity="25.1255" Positon="175.041 243.54" />
      <Point id="2" Intensity="16.5608" Positon="315.423 167.082" />
      <Point id="3" Intensity="16.2588" Positon="193.528 170.028" />
      <Point id="4" Intensity="16.0235" Positon="321.898 276.995" />
      <Point id="5" Intensity="15.0588" Positon="339.215 203.02" />
      <Point id="6" Intensity="14.5216" Positon="258.322 261.595" />
      <Point id="7" Intensity="10.0157" Positon="257.571 182.412" />
      <Point id="8" Intensity="8.45882" Positon="214.151 147.144" />
      <Point id="9" Intensity="6.49804" Positon="435.159 142.809" />
      <Point id="10" Intensity="5.89412" Positon="332.596 110.501" />
      <Point id="11" Intensity="5.76471" Positon="415.248 344.044" />
      <Point id="12" Intensity="1.73333" Positon="460.884 330.769" />
      <Point id="13" Intensity="1.4549" Positon="472.412 323" />
      <Point id="14" Intensity="1.23137" Positon="354.541 351" />
      <Point id="15" Intensity="1.12157" Positon="124.727 412.318" />
      <Point id="16" Intensity="1.12157" Positon="105 412" />
      <Point id="17" Intensity="1.0902" Positon="348.547 353" />
      <Point id="18" Intensity="1.01961" Positon="93 412.55" />
      <Point id="19" Intensity="0.764706" Positon="138 412" />
      <Point id="20" Intensity="0.662745" Positon="361 349" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_152">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="38" OriginalFrameIndex="152" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="199.039" SegmentationPoints="345.359 199.304 261.539 183.136 196.965 174.116 334.19 273.467 268.328 262.603 184.527 249.743" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="43.7216" Positon="184.527 249.743" />
      <Point id="1" Intensity="39.0157" Positon="196.965 174.116" />
      <Point id="2" Intensity="36.3137" Positon="217.911 150.359" />
      <Point id="3" Intensity="34.4824" Positon="334.19 273.467" />
      <Point id="4" Intensity="34.0078" Positon="345.359 199.304" />
      <Point id="5" Intensity="29.7882" Positon="268.328 262.603" />
      <Point id="6" Intensity="29.1176" Positon="319.162 164.794" />
      <Point id="7" Intensity="18.0235" Positon="261.539 183.136" />
      <Point id="8" Intensity="9.04706" Positon="430.73 335.045" />
      <Point id="9" Intensity="5.4902" Positon="332.586 110.473" />
      <Point id="10" Intensity="3.8549" Positon="226.543 384.463" />
      <Point id="11" Intensity="2.21569" Positon="363.977 348.511" />
      <Point id="12" Intensity="1.67451" Positon="476.515 308.515" />
      <Point id="13" Intensity="1.22353" Positon="232 143" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_156">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="39" OriginalFrameIndex="156" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="228.816" SegmentationPoints="354.598 193.08 270.405 185.017 204.872 182.343 350.234 268.331 282.971 263.319 198.549 257.934" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="56.2941" Positon="198.549 257.934" />
      <Point id="1" Intensity="44.6706" Positon="350.234 268.331" />
      <Point id="2" Intensity="38.6863" Positon="282.971 263.319" />
      <Point id="3" Intensity="34.8902" Positon="354.598 193.08" />
      <Point id="4" Intensity="32.4" Positon="204.872 182.343" />
      <Point id="5" Intensity="32.2863" Positon="223.278 156.179" />
      <Point id="6" Intensity="24.7765" Positon="325.685 160.835" />
      <Point id="7" Intensity="21.8745" Positon="270.405 185.017" />
      <Point id="8" Intensity="14.9333" Positon="76.1279 157.145" />
      <Point id="9" Intensity="11.7686" Positon="450.92 321.437" />
      <Point id="10" Intensity="7.75294" Positon="332.246 110.215" />
      <Point id="11" Intensity="2.41176" Positon="385.024 341.127" />
      <Point id="12" Intensity="1.75686" Positon="125 412.442" />
      <Point id="13" Intensity="1.73333" Positon="105 412" />
      <Point id="14" Intensity="1.12157" Positon="241 145" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_160">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="40" OriginalFrameIndex="160" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="199.506" SegmentationPoints="358.782 189.044 274.139 184.907 208.782 185.188 358.495 264.161 291.629 262.373 206.847 261.303" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="48.8157" Positon="206.847 261.303" />
      <Point id="1" Intensity="41.8431" Positon="358.495 264.161" />
      <Point id="2" Intensity="32.9569" Positon="208.782 185.188" />
      <Point id="3" Intensity="30.4353" Positon="226.005 158.909" />
      <Point id="4" Intensity="29.847" Positon="291.629 262.373" />
      <Point id="5" Intensity="29.6471" Positon="358.782 189.044" />
      <Point id="6" Intensity="22.3647" Positon="328.864 158.22" />
      <Point id="7" Intensity="18.251" Positon="77.8751 162.769" />
      <Point id="8" Intensity="16.3961" Positon="274.139 184.907" />
      <Point id="9" Intensity="5.61568" Positon="332.585 110.449" />
      <Point id="10" Intensity="3.70588" Positon="460.834 312.376" />
      <Point id="11" Intensity="2.47451" Positon="397.525 334.701" />
      <Point id="12" Intensity="1.07059" Positon="99 324" />
      <Point id="13" Intensity="1.07059" Positon="105 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_164">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="41" OriginalFrameIndex="164" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="227.141" SegmentationPoints="365.038 183.723 280.197 185.542 214.967 190.731 369.413 259.121 302.844 261.754 218.36 266.47" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="50.898" Positon="218.36 266.47" />
      <Point id="1" Intensity="49.9804" Positon="369.413 259.121" />
      <Point id="2" Intensity="45.1294" Positon="302.844 261.754" />
      <Point id="3" Intensity="34.1373" Positon="365.038 183.723" />
      <Point id="4" Intensity="33.2981" Positon="229.93 163.16" />
      <Point id="5" Intensity="29.8549" Positon="214.967 190.731" />
      <Point id="6" Intensity="20.3059" Positon="333.237 154.995" />
      <Point id="7" Intensity="17.1412" Positon="280.197 185.542" />
      <Point id="8" Intensity="12.3843" Positon="110.474 333.586" />
      <Point id="9" Intensity="7.82745" Positon="332.218 110.216" />
      <Point id="10" Intensity="6.65098" Positon="84.0979 176.351" />
      <Point id="11" Intensity="2.58824" Positon="476.074 299.926" />
      <Point id="12" Intensity="1.68235" Positon="105 412" />
      <Point id="13" Intensity="1.37647" Positon="355 167" />
      <Point id="14" Intensity="1.37647" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_168">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="42" OriginalFrameIndex="168" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="223.694" SegmentationPoints="372.214 176.807 287.743 186.181 223.187 196.996 383.518 251.559 318.118 259.859 233.79 272.223" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="51.3412" Positon="383.518 251.559" />
      <Point id="1" Intensity="48.7804" Positon="233.79 272.223" />
      <Point id="2" Intensity="45.0549" Positon="318.118 259.859" />
      <Point id="3" Intensity="34.6" Positon="76.6899 160.78" />
      <Point id="4" Intensity="34.451" Positon="235.758 168.252" />
      <Point id="5" Intensity="30.3098" Positon="372.214 176.807" />
      <Point id="6" Intensity="29.0471" Positon="223.187 196.996" />
      <Point id="7" Intensity="27.1255" Positon="337.096 149.625" />
      <Point id="8" Intensity="19.1608" Positon="287.743 186.181" />
      <Point id="9" Intensity="11.8" Positon="132.946 348.449" />
      <Point id="10" Intensity="9.76863" Positon="91.3689 191.646" />
      <Point id="11" Intensity="5.66274" Positon="332.595 110.436" />
      <Point id="12" Intensity="4.50588" Positon="432.843 313.627" />
      <Point id="13" Intensity="3.03922" Positon="134 145.654" />
      <Point id="14" Intensity="2.43137" Positon="360.455 160.568" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_172">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="43" OriginalFrameIndex="172" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="223.278" SegmentationPoints="376.855 171.253 293.091 185.916 229.369 200.339 392.242 245.693 328.131 257.405 244.194 274.778" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="52.3961" Positon="392.242 245.693" />
      <Point id="1" Intensity="44.7569" Positon="80.1892 171.5" />
      <Point id="2" Intensity="42.5765" Positon="328.131 257.405" />
      <Point id="3" Intensity="41.5137" Positon="244.194 274.778" />
      <Point id="4" Intensity="35.6196" Positon="239.587 171.427" />
      <Point id="5" Intensity="33.0275" Positon="376.855 171.253" />
      <Point id="6" Intensity="32.7647" Positon="229.369 200.339" />
      <Point id="7" Intensity="28.8196" Positon="340.353 146.608" />
      <Point id="8" Intensity="21" Positon="293.091 185.916" />
      <Point id="9" Intensity="10.8" Positon="147.989 356.595" />
      <Point id="10" Intensity="6.95686" Positon="97.4442 203.046" />
      <Point id="11" Intensity="5.7098" Positon="332.608 110.451" />
      <Point id="12" Intensity="5.62353" Positon="135.891 154.312" />
      <Point id="13" Intensity="3.1451" Positon="110.996 213.974" />
      <Point id="14" Intensity="2.09804" Positon="364.488 156" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_176">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="44" OriginalFrameIndex="176" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="223.69" SegmentationPoints="379.82 167.514 297.211 185.569 233.917 202.738 398.889 240.906 335.347 255.497 252.112 276.564" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="56.3216" Positon="398.889 240.906" />
      <Point id="1" Intensity="46" Positon="335.347 255.497" />
      <Point id="2" Intensity="44.3176" Positon="61.688 291.585" />
      <Point id="3" Intensity="42.2353" Positon="252.112 276.564" />
      <Point id="4" Intensity="35.4392" Positon="82.9898 179.081" />
      <Point id="5" Intensity="33.7137" Positon="342.34 144.009" />
      <Point id="6" Intensity="31.8706" Positon="243.07 173.599" />
      <Point id="7" Intensity="31.7686" Positon="379.82 167.514" />
      <Point id="8" Intensity="30.1333" Positon="233.917 202.738" />
      <Point id="9" Intensity="17.2314" Positon="297.211 185.569" />
      <Point id="10" Intensity="9.16079" Positon="159.44 362.186" />
      <Point id="11" Intensity="8.36471" Positon="454.3 297.301" />
      <Point id="12" Intensity="7.73333" Positon="332.249 110.21" />
      <Point id="13" Intensity="7.39608" Positon="138.011 159.884" />
      <Point id="14" Intensity="7.19216" Positon="107.304 151.768" />
      <Point id="15" Intensity="2.96863" Positon="115.277 220.242" />
      <Point id="16" Intensity="2.80392" Positon="366.38 152.369" />
      <Point id="17" Intensity="1.73333" Positon="105 412" />
      <Point id="18" Intensity="1.37647" Positon="102 210" />
      <Point id="19" Intensity="1.37647" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_180">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="45" OriginalFrameIndex="180" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="231.231" SegmentationPoints="383.178 162.934 301.618 185.033 239.432 205.516 406.188 235.215 343.731 252.918 260.744 278.208" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="57.1216" Positon="406.188 235.215" />
      <Point id="1" Intensity="53.9412" Positon="70.1888 300.294" />
      <Point id="2" Intensity="46.4863" Positon="343.731 252.918" />
      <Point id="3" Intensity="41.953" Positon="260.744 278.208" />
      <Point id="4" Intensity="34.6471" Positon="343.989 140.817" />
      <Point id="5" Intensity="32.4588" Positon="108.808 159.084" />
      <Point id="6" Intensity="32.2471" Positon="87.4303 188.543" />
      <Point id="7" Intensity="32.1726" Positon="239.432 205.516" />
      <Point id="8" Intensity="29.6549" Positon="383.178 162.934" />
      <Point id="9" Intensity="27.1647" Positon="246.952 175.677" />
      <Point id="10" Intensity="23.8431" Positon="301.618 185.033" />
      <Point id="11" Intensity="10.7608" Positon="141.072 166.646" />
      <Point id="12" Intensity="7.64314" Positon="172.62 368.157" />
      <Point id="13" Intensity="5.60392" Positon="332.61 110.479" />
      <Point id="14" Intensity="4.14118" Positon="121.216 228.048" />
      <Point id="15" Intensity="3.40392" Positon="368.9 148.384" />
      <Point id="16" Intensity="2.67451" Positon="462.529 290.387" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_184">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="46" OriginalFrameIndex="184" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="230.757" SegmentationPoints="385.852 158.641 305.493 184.219 243.62 206.923 411.511 230.415 349.832 250.423 268.153 278.916" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="57.2275" Positon="411.511 230.415" />
      <Point id="1" Intensity="49.6079" Positon="59.9298 275.436" />
      <Point id="2" Intensity="46.0117" Positon="349.832 250.423" />
      <Point id="3" Intensity="42.0392" Positon="268.153 278.916" />
      <Point id="4" Intensity="34.0706" Positon="385.852 158.641" />
      <Point id="5" Intensity="31.5412" Positon="243.62 206.923" />
      <Point id="6" Intensity="31.4392" Positon="346.051 138.459" />
      <Point id="7" Intensity="29.8431" Positon="76.5852 307.186" />
      <Point id="8" Intensity="28.8039" Positon="249.872 177.7" />
      <Point id="9" Intensity="22.5451" Positon="89.82 193.003" />
      <Point id="10" Intensity="19.8667" Positon="305.493 184.219" />
      <Point id="11" Intensity="17.5608" Positon="111.615 165.326" />
      <Point id="12" Intensity="13.2902" Positon="143.622 171.454" />
      <Point id="13" Intensity="11.5569" Positon="59.4883 255.301" />
      <Point id="14" Intensity="7.75687" Positon="332.208 110.209" />
      <Point id="15" Intensity="5.32549" Positon="184.212 372.179" />
      <Point id="16" Intensity="3.28235" Positon="74.5161 273.147" />
      <Point id="17" Intensity="3.1451" Positon="126.466 233.951" />
      <Point id="18" Intensity="2.56863" Positon="370.931 145" />
      <Point id="19" Intensity="1.73333" Positon="105 412" />
      <Point id="20" Intensity="1.52941" Positon="138 322" />
      <Point id="21" Intensity="1.37647" Positon="125 412" />
      <Point id="22" Intensity="1.32549" Positon="66 296" />
      <Point id="23" Intensity="1.22353" Positon="156 333" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_188">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="47" OriginalFrameIndex="188" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="235.176" SegmentationPoints="389.03 153.58 310.709 183.254 250.468 209.759 419.381 223.131 358.674 246.95 279.157 280.03" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="61.0941" Positon="419.381 223.131" />
      <Point id="1" Intensity="48.9686" Positon="358.674 246.95" />
      <Point id="2" Intensity="37.9725" Positon="279.157 280.03" />
      <Point id="3" Intensity="37.698" Positon="60.4895 269.17" />
      <Point id="4" Intensity="33.1922" Positon="85.9233 314.25" />
      <Point id="5" Intensity="33.1843" Positon="250.468 209.759" />
      <Point id="6" Intensity="32.8314" Positon="389.03 153.58" />
      <Point id="7" Intensity="28.1137" Positon="255.072 180.31" />
      <Point id="8" Intensity="27.4" Positon="348.1 134.678" />
      <Point id="9" Intensity="27.0353" Positon="114.957 175.353" />
      <Point id="10" Intensity="21.1255" Positon="310.709 183.254" />
      <Point id="11" Intensity="16.3765" Positon="96.9945 205.844" />
      <Point id="12" Intensity="13.4824" Positon="147.673 179.987" />
      <Point id="13" Intensity="7.83137" Positon="332.254 110.211" />
      <Point id="14" Intensity="5.28627" Positon="146.252 327.497" />
      <Point id="15" Intensity="4.98431" Positon="63.288 257.884" />
      <Point id="16" Intensity="4.81568" Positon="201.078 378.021" />
      <Point id="17" Intensity="4.65098" Positon="136.852 321.514" />
      <Point id="18" Intensity="4.18431" Positon="155.894 333.006" />
      <Point id="19" Intensity="3.27451" Positon="69.5413 286.828" />
      <Point id="20" Intensity="3" Positon="70.5686 267.227" />
      <Point id="21" Intensity="2.66275" Positon="134.351 242.788" />
      <Point id="22" Intensity="1.73333" Positon="105 412" />
      <Point id="23" Intensity="1.37647" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_192">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="48" OriginalFrameIndex="192" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="234.255" SegmentationPoints="390.292 151.397 312.381 182.804 252.668 210.5 421.896 220.515 362.209 245.263 283.017 280.183" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="59.3765" Positon="421.896 220.515" />
      <Point id="1" Intensity="51.0941" Positon="58.9005 256.169" />
      <Point id="2" Intensity="50.302" Positon="362.209 245.263" />
      <Point id="3" Intensity="39.1569" Positon="283.017 280.183" />
      <Point id="4" Intensity="32.1294" Positon="390.292 151.397" />
      <Point id="5" Intensity="31.0275" Positon="256.93 181.352" />
      <Point id="6" Intensity="29.8706" Positon="252.668 210.5" />
      <Point id="7" Intensity="27.0902" Positon="60.3273 268.745" />
      <Point id="8" Intensity="26.7373" Positon="116.415 178.575" />
      <Point id="9" Intensity="25.5922" Positon="348.926 133.265" />
      <Point id="10" Intensity="24.7412" Positon="90.8415 318.598" />
      <Point id="11" Intensity="23.4196" Positon="312.381 182.804" />
      <Point id="12" Intensity="15.4353" Positon="99.4205 209.667" />
      <Point id="13" Intensity="14.9961" Positon="149.319 182.696" />
      <Point id="14" Intensity="5.75294" Positon="146.12 327.397" />
      <Point id="15" Intensity="5.64706" Positon="332.572 110.458" />
      <Point id="16" Intensity="4.72941" Positon="136.951 321.59" />
      <Point id="17" Intensity="3.95686" Positon="164.439 337.521" />
      <Point id="18" Intensity="3.36471" Positon="73 292" />
      <Point id="19" Intensity="2.99216" Positon="155.102 332.633" />
      <Point id="20" Intensity="1.88627" Positon="269 158.513" />
      <Point id="21" Intensity="1.7451" Positon="374.485 139" />
      <Point id="22" Intensity="1.63137" Positon="209 380" />
      <Point id="23" Intensity="1.32549" Positon="138 246" />
      <Point id="24" Intensity="1.22353" Positon="82 282" />
    </FiducialPointCandidates>
  </TestCase>
  <TestCase id="USTC_FrameGrabber_ProbeRotationData_196">
    <Input ImageSeqFileName="USTC_FrameGrabber_ProbeRotationData.igs.mha" ImageSeqFrameIndex="49" OriginalFrameIndex="196" />
    <Output SegmentationSuccess="1" SegmentationQualityInIntensityScore="211.224" SegmentationPoints="392.011 148.348 315.287 182.321 256.674 211.791 426.198 216.16 366.992 243.166 291.502 280.347" />
    <FiducialPointCandidates>
      <Point id="0" Intensity="73.698" Positon="59.0507 256.291" />
      <Point id="1" Intensity="59.5961" Positon="426.198 216.16" />
      <Point id="2" Intensity="52.1725" Positon="366.992 243.166" />
      <Point id="3" Intensity="30.5569" Positon="259.723 181.585" />
      <Point id="4" Intensity="30.3961" Positon="99.7547 326.729" />
      <Point id="5" Intensity="30.1412" Positon="256.674 211.791" />
      <Point id="6" Intensity="29.4118" Positon="119.156 183.839" />
      <Point id="7" Intensity="25.1922" Positon="392.011 148.348" />
      <Point id="8" Intensity="23.7647" Positon="291.502 280.347" />
      <Point id="9" Intensity="23.4392" Positon="350.819 131.678" />
      <Point id="10" Intensity="20.3569" Positon="315.287 182.321" />
      <Point id="11" Intensity="19.1137" Positon="146.251 327.21" />
      <Point id="12" Intensity="17.8118" Positon="151.977 186.815" />
      <Point id="13" Intensity="14.9177" Positon="103.05 215.191" />
      <Point id="14" Intensity="9.23922" Positon="60.2513 269.19" />
      <Point id="15" Intensity="7.71765" Positon="332.231 110.21" />
      <Point id="16" Intensity="6.41176" Positon="171.388 340.41" />
      <Point id="17" Intensity="3.88627" Positon="84.9072 283.907" />
      <Point id="18" Intensity="2.90196" Positon="270.564 160.581" />
      <Point id="19" Intensity="2.24314" Positon="268 167.591" />
      <Point id="20" Intensity="1.68235" Positon="105 412" />
      <Point id="21" Intensity="1.47843" Positon="143 251" />
      <Point id="22" Intensity="1.37647" Positon="124 313" />
      <Point id="23" Intensity="1.37647" Positon="125 412" />
    </FiducialPointCandidates>
  </TestCase>
  <Statistics>
    <Segmentation MeanFoundFiducialsCount="6" MeanFiducialCandidateCount="18.89" />
  </Statistics>
</TestResults>